"""Nominal eye geometry shared by the simulator (which randomizes it) and planners (which use it as a prior).

Conventions (SI units): the world frame is the robot base frame; its origin lies on the retina at the
bottom of the eye cup, at the centre of the microscope view; +Z points up towards the microscope; +X is
image right. The retina is the inner surface of a sphere of radius `retina_radius_m` centred above the
origin. The needle enters through the trocar on the sclera from the -X side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

Vec3 = NDArray[np.float64]


def _default_trocar() -> Vec3:
    # 140° from the bottom pole of a 12 mm sphere: a pars-plana-like entry high on the -X side.
    polar_rad = math.radians(140.0)
    radius_m = 12e-3
    return np.array([-radius_m * math.sin(polar_rad), 0.0, radius_m - radius_m * math.cos(polar_rad)])


@dataclass(frozen=True)
class EyeGeometry:
    """Where the eye is: its centre and radius, the retina surface, and the scleral entry (trocar) point."""

    retina_radius_m: float = 12e-3
    trocar_m: Vec3 = field(default_factory=_default_trocar)

    @property
    def centre_m(self) -> Vec3:
        """Eye centre: the retina sphere's centre, straight above the world origin."""
        return np.array([0.0, 0.0, self.retina_radius_m])

    def retina_height_m(self, x_m: float | NDArray[np.float64],
                        y_m: float | NDArray[np.float64]) -> NDArray[np.float64]:
        """Height (Z) of the retina surface below the point (x, y); valid inside the eye cup."""
        r2 = np.asarray(x_m) ** 2 + np.asarray(y_m) ** 2
        radius = self.retina_radius_m
        return np.asarray(radius - np.sqrt(np.maximum(radius * radius - r2, 0.0)), dtype=float)

    def retina_height_at(self, x_m: float, y_m: float) -> float:
        """`retina_height_m` of one point, in floats: the same IEEE operations without arrays (the
        simulator's physics asks it every step)."""
        x, y = float(x_m), float(y_m)
        radius = self.retina_radius_m
        return radius - math.sqrt(max(radius * radius - (x * x + y * y), 0.0))

    def height_above_retina_m(self, point_m: Vec3) -> float:
        """Vertical distance from a point down to the retina surface (negative below it)."""
        return float(point_m[2] - self.retina_height_m(point_m[0], point_m[1]))
