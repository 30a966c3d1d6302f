"""Breathing-like eye motion: a smooth cyclic offset of the whole eye (retina, veins), mostly along Z.

The eye moves; the needle does not. Physics and rendering work in the eye's own frame, so the server
subtracts `offset_m(t)` from world points before asking the scene, and adds it back to what it reports.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rvc_bt.errors import UsageError

Array = NDArray[np.float64]

# Share of the amplitude per axis and phase (rad): mostly Z, a smaller, slightly lagging XY sway.
_GAIN = (0.25, 0.15, 1.0)
_PHASE_RAD = (0.6, 1.3, 0.0)


@dataclass(frozen=True)
class EyeMotion:
    """Periodic eye offset of peak Z amplitude `amplitude_m` at `frequency_hz`; zero offset at t = 0."""

    amplitude_m: float = 0.0
    frequency_hz: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.amplitude_m) and self.amplitude_m >= 0.0):
            raise UsageError(f"eye motion: amplitude must be >= 0 m, got {self.amplitude_m!r}")
        if not (math.isfinite(self.frequency_hz) and self.frequency_hz >= 0.0):
            raise UsageError(f"eye motion: frequency must be >= 0 Hz, got {self.frequency_hz!r}")

    @property
    def enabled(self) -> bool:
        """True when the eye actually moves."""
        return self.amplitude_m > 0.0 and self.frequency_hz > 0.0

    def offset_m(self, t_s: float) -> Array:
        """Eye displacement (x, y, z) in metres at time t (smooth, starts at zero)."""
        if not self.enabled:
            return np.zeros(3)
        w = 2.0 * math.pi * self.frequency_hz * t_s
        return np.array([self.amplitude_m * g * (math.sin(w + p) - math.sin(p))
                         for g, p in zip(_GAIN, _PHASE_RAD, strict=True)])

    def velocity_m_s(self, t_s: float) -> Array:
        """Eye velocity (x, y, z) in m/s at time t."""
        if not self.enabled:
            return np.zeros(3)
        omega = 2.0 * math.pi * self.frequency_hz
        w = omega * t_s
        return np.array([self.amplitude_m * g * omega * math.cos(w + p)
                         for g, p in zip(_GAIN, _PHASE_RAD, strict=True)])

