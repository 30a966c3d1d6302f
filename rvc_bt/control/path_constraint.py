"""Geometric constraints on the tip's path that skills impose on the MPC: free, a plane, or a line.

Navigation at a safe height keeps the tip on a horizontal plane; lowering keeps it on a vertical line;
insertion keeps it on the line of the needle's tip segment. Each is expressed as (at most two) unit
normals n_i and a point c: the MPC keeps |n_i · (p - c)| within a small tolerance at every horizon step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rvc_bt.errors import ControlError

Array = NDArray[np.float64]


def _unit(vector: Array, what: str) -> Array:
    v = np.asarray(vector, dtype=float)
    norm = float(np.linalg.norm(v))
    if v.shape != (3,) or not np.isfinite(norm) or norm < 1e-12:
        raise ControlError(f"{what} must be a finite, non-zero 3-vector, got {vector!r}")
    return v / norm


def _perpendicular_pair(direction: Array) -> tuple[Array, Array]:
    helper = np.array([1.0, 0.0, 0.0]) if abs(direction[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    first = np.cross(direction, helper)
    first /= np.linalg.norm(first)
    return first, np.cross(direction, first)


@dataclass(frozen=True)
class PathConstraint:
    """Normals (0, 1 or 2 rows of unit vectors) and the point they are measured from."""

    normals: Array
    point_m: Array
    kind: str

    @staticmethod
    def free() -> PathConstraint:
        """No path constraint: the tip may move in any direction."""
        return PathConstraint(np.zeros((0, 3)), np.zeros(3), "free")

    @staticmethod
    def plane(point_m: Array, normal: Array) -> PathConstraint:
        """Keep the tip on the plane through `point_m` with normal `normal`."""
        return PathConstraint(_unit(normal, "plane normal")[None, :], _point(point_m), "plane")

    @staticmethod
    def line(point_m: Array, direction: Array) -> PathConstraint:
        """Keep the tip on the line through `point_m` along `direction`."""
        first, second = _perpendicular_pair(_unit(direction, "line direction"))
        return PathConstraint(np.vstack([first, second]), _point(point_m), "line")

    def deviation_m(self, tip_m: Array) -> Array:
        """Signed distances of the tip from the constraint along each normal."""
        return np.asarray(self.normals @ (np.asarray(tip_m, dtype=float) - self.point_m))


def _point(point_m: Array) -> Array:
    p = np.asarray(point_m, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ControlError(f"constraint point must be 3 finite numbers in metres, got {point_m!r}")
    return p
