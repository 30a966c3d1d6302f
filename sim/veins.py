"""Retinal veins of the simulated eye: one vein's geometry and wall strength, and the random network generator.

A vein is a tube lying ON the retina: its centreline is an XY polyline in the world frame (points ~30 µm
apart), its radius varies slowly along it (diameters 60–120 µm), and its wall has a per-vein thickness and
puncture force. The generator draws a few curved main veins across the view plus thinner branches that
leave them at bifurcations; crossings happen where main veins meet.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from rvc_bt.errors import UsageError

FloatArray = NDArray[np.float64]

MIN_RADIUS_M = 30e-6
MAX_RADIUS_M = 60e-6
STEP_M = 30e-6


@dataclass(frozen=True, eq=False)
class Vein:
    """One vein: centreline (K, 2) world XY in metres, radius (K,) per point, and its wall properties."""

    centreline_m: FloatArray
    radius_m: FloatArray
    puncture_force_n: float
    wall_thickness_m: float

    def __post_init__(self) -> None:
        c, r = np.asarray(self.centreline_m), np.asarray(self.radius_m)
        if c.ndim != 2 or c.shape[1] != 2 or c.shape[0] < 2:
            raise UsageError(f"Vein.centreline_m: expected shape (K>=2, 2), got {c.shape}")
        if r.shape != (c.shape[0],):
            raise UsageError(f"Vein.radius_m: expected shape ({c.shape[0]},), got {r.shape}")

    @property
    def segment_count(self) -> int:
        """Number of polyline segments (points − 1)."""
        return int(self.centreline_m.shape[0] - 1)

    @cached_property
    def _segments(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """Segment start x, y, direction x, y and squared length, cached for `closest`."""
        c = np.asarray(self.centreline_m, dtype=np.float64)
        ab = c[1:] - c[:-1]
        return c[:-1, 0].copy(), c[:-1, 1].copy(), ab[:, 0].copy(), ab[:, 1].copy(), np.maximum(
            ab[:, 0] ** 2 + ab[:, 1] ** 2, 1e-30)

    @cached_property
    def bounds_m(self) -> tuple[float, float, float, float]:
        """(x_min, y_min, x_max, y_max) of the tube: the centreline's box grown by the largest radius."""
        c, r = self.centreline_m, float(np.max(self.radius_m))
        return (float(c[:, 0].min()) - r, float(c[:, 1].min()) - r, float(c[:, 0].max()) + r,
                float(c[:, 1].max()) + r)

    def may_cover(self, x_m: float, y_m: float) -> bool:
        """Cheap test: False means (x, y) is certainly outside the tube."""
        b = self.bounds_m
        return b[0] <= x_m <= b[2] and b[1] <= y_m <= b[3]

    def closest(self, xy_m: NDArray[np.floating] | tuple[float, float]) -> tuple[float, float, int]:
        """Return (lateral distance to the centreline, radius there, segment index) for one XY point."""
        px, py = float(xy_m[0]), float(xy_m[1])
        ax, ay, abx, aby, len2 = self._segments
        dx, dy = px - ax, py - ay
        t = np.clip((dx * abx + dy * aby) / len2, 0.0, 1.0)
        ex, ey = dx - t * abx, dy - t * aby
        d2 = ex * ex + ey * ey
        k = int(np.argmin(d2))
        radius = float(self.radius_m[k] + t[k] * (self.radius_m[k + 1] - self.radius_m[k]))
        return float(math.sqrt(d2[k])), radius, k

    def point_at(self, index: int, fraction: float = 0.0) -> FloatArray:
        """World XY of the point `fraction` of the way along segment `index`."""
        a, b = self.centreline_m[index], self.centreline_m[min(index + 1, self.segment_count)]
        return np.asarray(a + fraction * (b - a), dtype=np.float64)

    def heading_at(self, index: int) -> FloatArray:
        """Unit XY direction of segment `index`."""
        d = self.centreline_m[index + 1] - self.centreline_m[index]
        return np.asarray(d / max(float(np.linalg.norm(d)), 1e-30), dtype=np.float64)


def _walk(rng: np.random.Generator, start_m: FloatArray, heading_rad: float, length_m: float,
          curvature_per_m: float, bounds_m: tuple[float, float]) -> FloatArray:
    """Random smooth walk: heading driven by a low-pass random curvature; stops outside the bounds box."""
    steps = max(int(length_m / STEP_M), 2)
    kappa = rng.normal(0.0, curvature_per_m, steps)
    kernel = np.hanning(31)
    kappa = np.convolve(kappa, kernel / kernel.sum() * 4.0, mode="same")
    kappa += rng.normal(0.0, curvature_per_m * 0.4)  # a steady bend for the whole vein
    headings = heading_rad + np.cumsum(kappa * STEP_M)
    deltas = STEP_M * np.stack([np.cos(headings), np.sin(headings)], axis=1)
    pts = np.vstack([start_m[None, :], start_m[None, :] + np.cumsum(deltas, axis=0)])
    inside = (np.abs(pts[:, 0]) <= bounds_m[0]) & (np.abs(pts[:, 1]) <= bounds_m[1])
    leave = np.nonzero(~inside[1:])[0]
    end = int(leave[0]) + 2 if leave.size else pts.shape[0]
    return pts[:end]


def _ends_inside(pts_m: FloatArray, hx: float, hy: float) -> bool:
    """True when a walk stopped inside the box |x| <= hx, |y| <= hy (it ran out of length, not of room)."""
    return bool(abs(pts_m[-1, 0]) <= hx and abs(pts_m[-1, 1]) <= hy)


def _radius_profile(rng: np.random.Generator, count: int, r0_m: float, taper_per_m: float) -> FloatArray:
    """Slowly varying radius along a vein: base radius, slight taper, a gentle ripple; clipped to limits."""
    s = np.arange(count) * STEP_M
    wavelength = rng.uniform(0.6e-3, 1.5e-3)
    ripple = 0.05 * np.sin(2 * math.pi * s / wavelength + rng.uniform(0, 2 * math.pi))
    r = r0_m * (1.0 - taper_per_m * s) * (1.0 + ripple)
    return np.clip(r, MIN_RADIUS_M, MAX_RADIUS_M)


# Wall strength: log-uniform between a floor and a ceiling set by the vein's lumen. The floor sits above what
# the contact detector's overshoot stores (max 13.5 µm × ~171 N/m ≈ 2.3 mN over 200 lowerings), so a wall does
# not give while lowering. The ceiling keeps the push stored at puncture (F / k_series, the nominal tip's
# depth past the wall when it gives) within LUMEN_FILL of the lumen's diameter, so the pop lands in the lumen
# and not on the lower wall (a 6 mN wall on a 30 µm-radius vein with a 12 µm wall did: a double puncture).
PUNCTURE_FORCE_MIN_N = 2.5e-3
PUNCTURE_FORCE_MAX_N = 12e-3
PUSH_STIFFNESS_N_M = 155.0  # the softest needle–vein series stiffness (sim.tissue.TissueParams, vein −20 %)
LUMEN_FILL = 0.7


def puncture_force_ceiling_n(radius_m: float, wall_m: float) -> float:
    """The strongest wall a vein of this (median) radius and wall thickness may have (N)."""
    lumen_diameter_m = 2.0 * max(radius_m - wall_m, 0.0)
    return min(PUNCTURE_FORCE_MAX_N, LUMEN_FILL * lumen_diameter_m * PUSH_STIFFNESS_N_M)


def _wall(rng: np.random.Generator, radius_m: NDArray[np.float64]) -> tuple[float, float]:
    """Per-vein puncture force (log-uniform 2.5 mN .. ceiling, subtle and strong walls) and wall thickness."""
    u = float(rng.uniform(0.0, 1.0))  # the same two draws as ever: the vein geometry after them is unchanged
    wall = float(rng.uniform(10e-6, 15e-6))
    hi = max(puncture_force_ceiling_n(float(np.median(radius_m)), wall), PUNCTURE_FORCE_MIN_N * 1.2)
    force = float(math.exp(math.log(PUNCTURE_FORCE_MIN_N) + u * (math.log(hi) - math.log(PUNCTURE_FORCE_MIN_N))))
    return force, wall


def generate_veins(rng: np.random.Generator, half_extent_m: tuple[float, float]) -> tuple[Vein, ...]:
    """Draw a vein network covering the box |x| <= hx, |y| <= hy: 2–3 main veins plus 2–4 branches."""
    hx, hy = half_extent_m
    veins: list[Vein] = []
    n_main = int(rng.integers(2, 4))
    base_dir = rng.uniform(0, math.pi)
    for i in range(n_main):
        # Main veins cross the view in different directions so that some of them cross.
        direction = base_dir + i * math.pi / n_main + rng.normal(0, 0.25)
        through = np.array([rng.uniform(-0.5, 0.5) * hx, rng.uniform(-0.5, 0.5) * hy])
        back = -np.array([math.cos(direction), math.sin(direction)])
        # Start where the line through `through` leaves the box backwards, so the vein spans the view.
        with np.errstate(divide="ignore"):
            exits = (np.array([hx, hy]) * 1.05 - np.sign(back) * through) / np.abs(back)
        start = through + back * float(np.min(exits))
        span = 2.5 * math.hypot(hx, hy)
        pts = _walk(rng, start, direction, span, 0.35e3, (hx * 1.1, hy * 1.1))
        if pts.shape[0] < 20 or _ends_inside(pts, hx, hy):
            continue
        radius = _radius_profile(rng, pts.shape[0], rng.uniform(46e-6, 58e-6), rng.uniform(0.0, 40.0))
        veins.append(Vein(pts, radius, *_wall(rng, radius)))
    mains = list(veins)
    for _ in range(int(rng.integers(2, 5))):
        parent = mains[int(rng.integers(0, len(mains)))]
        k = int(rng.integers(parent.segment_count // 5, parent.segment_count * 4 // 5))
        h = parent.heading_at(k)
        side = 1.0 if rng.random() < 0.5 else -1.0
        angle = math.atan2(h[1], h[0]) + side * rng.uniform(math.radians(30), math.radians(70))
        pts = _walk(rng, parent.point_at(k), angle, 20e-3, 0.6e3, (hx * 1.1, hy * 1.1))
        if pts.shape[0] < 20 or _ends_inside(pts, hx, hy):
            continue  # a branch that curls back would end bluntly in view
        parent_r = float(parent.radius_m[k])
        r0 = min(rng.uniform(32e-6, 42e-6), parent_r * 0.9)
        radius = _radius_profile(rng, pts.shape[0], r0, rng.uniform(0.0, 60.0))
        veins.append(Vein(pts, radius, *_wall(rng, radius)))
    return tuple(veins)
