"""Per-frame sensor noise and illumination drift, cheap and deterministic per (scene, frame index).

Fresh Gaussian noise per frame costs more than the whole render budget, so a small bank of noise images
is drawn once per scene and each frame picks one and a shift from a hash of its frame index. Noise is
stored as uint8 offset by `NOISE_OFFSET`, so the renderer applies gain and noise in one OpenCV pass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from rvc_bt.errors import UsageError
from sim.scene import FundusAppearance

BANK_SIZE = 4  # x 32 x 32 shifts: 4096 distinct noise frames
SHIFT_RANGE_PX = 32
FRAME_RATE_HZ = 30.0
NOISE_OFFSET = 128  # a stored value v means noise v − NOISE_OFFSET grey levels


def mix_hash(*values: int) -> int:
    """SplitMix64-style hash of integers: a stable per-frame pseudo-random number (no global RNG)."""
    x = 0x9E3779B97F4A7C15
    for v in values:
        x ^= (int(v) & 0xFFFFFFFFFFFFFFFF) + 0x9E3779B97F4A7C15 + ((x << 6) & 0xFFFFFFFFFFFFFFFF) + (x >> 2)
        x &= 0xFFFFFFFFFFFFFFFF
        x = ((x ^ (x >> 30)) * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
        x = ((x ^ (x >> 27)) * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
        x ^= x >> 31
    return x


@dataclass(frozen=True, eq=False)
class NoiseBank:
    """Precomputed noise images, larger than the frame by SHIFT_RANGE_PX, as uint8 offset by NOISE_OFFSET."""

    offset_noise: NDArray[np.uint8]  # (BANK_SIZE, H + S, W + S, 3)
    key: int

    @classmethod
    def build(cls, height_px: int, width_px: int, sigma: float, key: int) -> NoiseBank:
        """Draw the bank from `key` with per-pixel Gaussian noise of `sigma` grey levels, lightly correlated."""
        rng = np.random.default_rng(key)
        shape = (BANK_SIZE, height_px + SHIFT_RANGE_PX, width_px + SHIFT_RANGE_PX, 3)
        noise = rng.standard_normal(shape, dtype=np.float32)
        for i in range(BANK_SIZE):  # a touch of spatial correlation, as a demosaiced sensor has
            noise[i] = cv2.GaussianBlur(noise[i], (0, 0), 0.5)
        noise *= np.float32(sigma) / max(float(noise.std()), 1e-6)
        offset_noise = np.clip(np.rint(noise) + NOISE_OFFSET, 0, 255).astype(np.uint8)
        return cls(offset_noise, key)

    def frame_noise(self, frame_index: int, height_px: int, width_px: int) -> NDArray[np.uint8]:
        """This frame's (H, W, 3) noise, offset by NOISE_OFFSET (a view into the bank: do not write)."""
        r = mix_hash(self.key, frame_index)
        k = r % BANK_SIZE
        dy = (r >> 8) % SHIFT_RANGE_PX
        dx = (r >> 16) % SHIFT_RANGE_PX
        return self.offset_noise[k, dy:dy + height_px, dx:dx + width_px]

    def expose(self, lit: NDArray[np.uint8], gain: float, frame_index: int,
               out: NDArray[np.uint8] | None = None) -> NDArray[np.uint8]:
        """The sensor's output for a lit image: saturate(round(lit × gain + noise)), one OpenCV pass.

        `out` (the lit image's shape, uint8, C-contiguous) receives it in place, e.g. a frame's payload
        buffer (`FramePayload`), and is returned; None returns a new image."""
        h, w = lit.shape[:2]
        noise = self.frame_noise(frame_index, h, w)
        if out is None:
            return np.asarray(cv2.addWeighted(lit, gain, noise, 1.0, -float(NOISE_OFFSET)), np.uint8)
        if out.shape != lit.shape or out.dtype != np.uint8 or not out.flags.c_contiguous \
                or not out.flags.writeable:
            raise UsageError(f"expose: out must be a writable C-contiguous uint8 image of shape {lit.shape}, "
                             f"got {out.dtype} {out.shape}")
        cv2.addWeighted(lit, gain, noise, 1.0, -float(NOISE_OFFSET), dst=out)  # in place: out is C-contiguous
        return out


def illumination_gain(look: FundusAppearance, frame_index: int) -> float:
    """Slow global brightness drift at this frame: 1 plus two slow sinusoids of the eye's amplitude."""
    t_s = frame_index / FRAME_RATE_HZ
    f1, f2 = look.drift_freqs_hz
    p1, p2 = look.drift_phases_rad
    wave = 0.7 * math.sin(2 * math.pi * f1 * t_s + p1) + 0.3 * math.sin(2 * math.pi * f2 * t_s + p2)
    return 1.0 + look.drift_amplitude * wave
