"""The simulated eye scene: one randomized eye (veins, fundus appearance, lighting, sensor) per seed.

`make_scene(seed)` is deterministic per seed. The scene is the ground truth the physics (`sim.tissue`) and
the renderer (`sim.render`) share: vein geometry on the retina, what the needle tip hits going straight
down, and goal pixels a trial may ask for. All queries are in the eye's own frame; a caller that moves the
eye (breathing motion) subtracts the eye offset first.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field, fields
from functools import cached_property

import cv2
import numpy as np
from numpy.typing import NDArray

from rvc_bt.errors import UsageError
from rvc_bt.model.eye import EyeGeometry
from sim.camera_model import CameraModel
from sim.veins import Vein, generate_veins

# Goal candidates: diameter at least 76 µm, this far from image borders and other veins, inside this X band.
GOAL_MIN_RADIUS_M = 38e-6
GOAL_BORDER_PX = 60.0
GOAL_CLEARANCE_M = 150e-6
GOAL_X_RANGE_M = (-1.2e-3, 2.0e-3)
GOAL_MIN_SPACING_M = 100e-6
# A goal's vein runs within this angle of the needle's approach (seen from above), as a surgeon picks it: a
# needle at ~25° to the retina crossing a vein at a steep angle has only ~35 µm of lumen before the far wall.
GOAL_MAX_APPROACH_ANGLE_DEG = 25.0
SCENE_MARGIN_M = 0.5e-3
MIN_GOAL_POINTS = 20
VEIN_GRID_CELL_M = 25e-6
MAX_VEINS = 60  # the lookup grid keeps one bit per vein


@dataclass(frozen=True)
class FundusAppearance:
    """Per-eye look: colours, texture, illumination, shadow light and sensor noise (all randomized)."""

    base_bgr: tuple[float, float, float] = (45.0, 95.0, 205.0)
    texture_contrast: float = 0.10
    mottle_contrast: float = 0.12
    vein_bgr: tuple[float, float, float] = (32.0, 38.0, 118.0)
    vein_opacity: float = 0.9
    reflex_strength: float = 0.35
    vignette_strength: float = 0.45
    illumination_centre_px: tuple[float, float] = (0.0, 0.0)  # offset of the light spot from the view centre
    global_blur_sigma_px: float = 0.7
    noise_sigma: float = 3.0  # grey levels
    drift_amplitude: float = 0.02  # relative brightness
    drift_freqs_hz: tuple[float, float] = (0.07, 0.23)
    drift_phases_rad: tuple[float, float] = (0.0, 1.0)
    light_offset_per_height: tuple[float, float] = (0.15, -0.45)  # shadow XY shift per metre of height
    shadow_strength: float = 0.5
    shadow_sigma_px_per_mm: float = 6.0
    shadow_decay_height_m: float = 3e-3
    needle_brightness: float = 1.0
    texture_seed: int = 0


@dataclass(frozen=True, eq=False)
class EyeScene:
    """One simulated eye: geometry, its veins (drawing order: later over earlier), camera and appearance."""

    seed: int
    eye: EyeGeometry
    camera: CameraModel
    veins: tuple[Vein, ...]
    appearance: FundusAppearance = field(default_factory=FundusAppearance)
    margin_m: float = SCENE_MARGIN_M

    def __post_init__(self) -> None:
        if len(self.veins) > MAX_VEINS:
            raise UsageError(f"EyeScene: at most {MAX_VEINS} veins, got {len(self.veins)}")

    @cached_property
    def _vein_grid(self) -> tuple[NDArray[np.int64], float, float, float]:
        """Bitmask grid (bit i: vein i may cover the cell), its origin x, y and cell size, all in metres.

        A conservative rasterization (tube radius plus two cells) so a lookup can skip every vein that
        certainly misses a point: most queries then test no vein at all.
        """
        cell = VEIN_GRID_CELL_M
        half_x = self.camera.width_px / 2.0 / self.camera.px_per_m + 2 * self.margin_m
        half_y = self.camera.height_px / 2.0 / self.camera.px_per_m + 2 * self.margin_m
        nx, ny = int(2 * half_x / cell) + 1, int(2 * half_y / cell) + 1
        grid = np.zeros((ny, nx), np.int64)
        for i, vein in enumerate(self.veins):
            mask = np.zeros((ny, nx), np.uint8)
            pts = np.round((vein.centreline_m + np.array([half_x, half_y])) / cell * 16).astype(np.int32)
            reach = float(np.max(vein.radius_m)) / cell + 2.0
            cv2.polylines(mask, [pts.reshape(-1, 1, 2)], False, 1, thickness=int(2 * reach + 1), shift=4)
            grid |= mask.astype(np.int64) << i
        return grid, -half_x, -half_y, cell

    def _veins_near(self, x_m: float, y_m: float) -> list[int]:
        """Indices of the veins whose tube may cover (x, y) (all veins outside the grid)."""
        grid, x0, y0, cell = self._vein_grid
        j, i = int((x_m - x0) / cell + 0.5), int((y_m - y0) / cell + 0.5)
        if not (0 <= i < grid.shape[0] and 0 <= j < grid.shape[1]):
            return list(range(len(self.veins)))
        bits = int(grid[i, j])
        return [k for k in range(len(self.veins)) if bits >> k & 1]

    def surface_height_m(self, x_m: float, y_m: float) -> tuple[float, int | None]:
        """Height of what the tip hits going straight down at (x, y): top wall of the highest vein, or the retina."""
        retina = float(self.eye.retina_height_m(x_m, y_m))
        best, index = retina, None
        for i in self._veins_near(x_m, y_m):
            d, r, _ = self.veins[i].closest((x_m, y_m))
            if d < r:
                top = retina + r + math.sqrt(r * r - d * d)
                if top > best:
                    best, index = top, i
        return best, index

    def vein_at(self, x_m: float, y_m: float) -> tuple[int | None, float]:
        """(index of the vein whose tube covers (x, y), lateral distance to its centreline).

        Where several cover the point, the one with the nearest centreline wins. Where none does, the index
        is None and the distance is to the nearest centreline of any vein.
        """
        best_in: tuple[int | None, float] = (None, math.inf)
        nearest = math.inf
        for i, vein in enumerate(self.veins):
            d, r, _ = vein.closest((x_m, y_m))
            nearest = min(nearest, d)
            if d < r and d < best_in[1]:
                best_in = (i, d)
        return best_in if best_in[0] is not None else (None, nearest)

    def goal_points_m(self) -> NDArray[np.float64]:
        """All centreline points fit as goals, (N, 3) as (x, y, vein index) in metres."""
        cam = self.camera
        rows = []
        for i, vein in enumerate(self.veins):
            pts, r = vein.centreline_m, vein.radius_m
            ok = r >= GOAL_MIN_RADIUS_M
            ok &= cam.contains_px(cam.project(pts), GOAL_BORDER_PX)
            ok &= (pts[:, 0] >= GOAL_X_RANGE_M[0]) & (pts[:, 0] <= GOAL_X_RANGE_M[1])
            idx = np.arange(pts.shape[0])
            ok &= (idx >= 5) & (idx <= pts.shape[0] - 6)  # away from a branch's free end
            ok &= _aligned_with_approach(pts, np.asarray(self.eye.trocar_m, dtype=np.float64)[:2])
            for j, other in enumerate(self.veins):
                if j == i or not ok.any():
                    continue
                d = _distance_to_polyline(pts[ok], other.centreline_m)
                clear = d >= r[ok] + float(other.radius_m.max()) + GOAL_CLEARANCE_M
                ok[np.nonzero(ok)[0][~clear]] = False
            sel = pts[ok]
            rows.append(np.column_stack([sel, np.full(sel.shape[0], float(i))]))
        return np.vstack(rows) if rows else np.zeros((0, 3))

    def goal_candidates_px(self, n: int, rng: np.random.Generator) -> list[tuple[float, float]]:
        """Up to `n` goal pixels (u, v) on vein centrelines, well inside the image and clear of crossings.

        Drawn with `rng` without replacement, at least 100 µm apart; fewer than `n` only when the eye
        does not have that many distinct points.
        """
        if n < 0:
            raise UsageError(f"goal_candidates_px: n must be >= 0, got {n}")
        pool = self.goal_points_m()
        order = rng.permutation(pool.shape[0])
        chosen: list[NDArray[np.float64]] = []
        for k in order:
            if len(chosen) >= n:
                break
            p = pool[k, :2]
            if all(float(np.hypot(*(p - c))) >= GOAL_MIN_SPACING_M for c in chosen):
                chosen.append(p)
        return [(float(uv[0]), float(uv[1])) for uv in (self.camera.project(c) for c in chosen)]

    def digest(self) -> str:
        """SHA-256 over every number that defines the scene: equal digests mean identical eyes."""
        h = hashlib.sha256()
        h.update(repr((self.seed, self.eye.retina_radius_m, self.camera, self.margin_m)).encode())
        h.update(np.asarray(self.eye.trocar_m, dtype=np.float64).tobytes())
        h.update(repr(tuple(getattr(self.appearance, f.name) for f in fields(self.appearance))).encode())
        for vein in self.veins:
            h.update(vein.centreline_m.astype(np.float64).tobytes())
            h.update(vein.radius_m.astype(np.float64).tobytes())
            h.update(repr((vein.puncture_force_n, vein.wall_thickness_m)).encode())
        return h.hexdigest()


def _distance_to_polyline(points_m: NDArray[np.float64], polyline_m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Distance from each point (N, 2) to a polyline (K, 2)."""
    a = polyline_m[:-1][None, :, :]
    ab = (polyline_m[1:] - polyline_m[:-1])[None, :, :]
    ap = points_m[:, None, :] - a
    t = np.clip(np.sum(ap * ab, axis=2) / np.maximum(np.sum(ab * ab, axis=2), 1e-30), 0.0, 1.0)
    diff = ap - t[:, :, None] * ab
    return np.asarray(np.sqrt(np.min(np.sum(diff * diff, axis=2), axis=1)), dtype=np.float64)


def random_appearance(rng: np.random.Generator) -> FundusAppearance:
    """Draw a per-eye appearance: fundus hue and brightness, vein tint, vignette, lighting, noise and drift."""
    brightness = rng.uniform(0.8, 1.1)
    red = rng.uniform(185.0, 225.0) * brightness
    green = min(rng.uniform(70.0, 115.0), rng.uniform(0.38, 0.5) * red / brightness) * brightness  # orange, not yellow
    blue = rng.uniform(28.0, 60.0) * brightness
    light_az = rng.uniform(math.radians(55), math.radians(125)) * (1 if rng.random() < 0.5 else -1)
    light_tan = math.tan(rng.uniform(math.radians(18), math.radians(35)))
    return FundusAppearance(
        base_bgr=(blue, green, min(red, 240.0)),
        texture_contrast=rng.uniform(0.06, 0.14),
        mottle_contrast=rng.uniform(0.06, 0.18),
        vein_bgr=(rng.uniform(25, 40) * brightness, rng.uniform(20, 35) * brightness,
                  rng.uniform(110, 150) * brightness),
        vein_opacity=rng.uniform(0.8, 0.92),
        reflex_strength=rng.uniform(0.2, 0.45),
        vignette_strength=rng.uniform(0.3, 0.6),
        illumination_centre_px=(rng.uniform(-80, 80), rng.uniform(-60, 60)),
        global_blur_sigma_px=rng.uniform(0.5, 0.9),
        noise_sigma=rng.uniform(1.5, 4.5),
        drift_amplitude=rng.uniform(0.005, 0.03),
        drift_freqs_hz=(rng.uniform(0.03, 0.1), rng.uniform(0.15, 0.4)),
        drift_phases_rad=(rng.uniform(0, 2 * math.pi), rng.uniform(0, 2 * math.pi)),
        light_offset_per_height=(light_tan * math.cos(light_az), light_tan * math.sin(light_az)),
        shadow_strength=rng.uniform(0.35, 0.6),
        shadow_sigma_px_per_mm=rng.uniform(4.0, 8.0),
        shadow_decay_height_m=rng.uniform(1.5e-3, 3e-3),
        needle_brightness=rng.uniform(0.85, 1.1),
        texture_seed=int(rng.integers(0, 2**31 - 1)),
    )


def _aligned_with_approach(pts_m: NDArray[np.float64], trocar_xy_m: NDArray[np.float64]) -> NDArray[np.bool_]:
    """Per centreline point: the vein's heading is within GOAL_MAX_APPROACH_ANGLE_DEG of the needle's approach.

    The needle's tip segment points, seen from above, along the line from the trocar to the tip.
    """
    xy = pts_m[:, :2]
    heading = np.gradient(xy, axis=0)
    approach = xy - trocar_xy_m[None, :]
    cos = np.abs(np.einsum("ij,ij->i", heading, approach))
    cos /= np.maximum(np.linalg.norm(heading, axis=1) * np.linalg.norm(approach, axis=1), 1e-30)
    return np.asarray(cos >= math.cos(math.radians(GOAL_MAX_APPROACH_ANGLE_DEG)))


def make_scene(seed: int, camera: CameraModel | None = None, eye: EyeGeometry | None = None) -> EyeScene:
    """Build the eye for `seed` (deterministic): a vein network with enough goal points and a random look."""
    camera = camera or CameraModel()
    eye = eye or EyeGeometry()
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5CE1E]))
    appearance = random_appearance(rng)
    half = (camera.width_px / 2.0 / camera.px_per_m + SCENE_MARGIN_M,
            camera.height_px / 2.0 / camera.px_per_m + SCENE_MARGIN_M)
    scene = None
    for _ in range(50):
        veins = generate_veins(rng, half)
        scene = EyeScene(seed=int(seed), eye=eye, camera=camera, veins=veins, appearance=appearance)
        if len(veins) >= 2 and scene.goal_points_m().shape[0] >= MIN_GOAL_POINTS:
            return scene
    raise UsageError(f"make_scene(seed={seed}): no vein network with {MIN_GOAL_POINTS} goal points in 50 tries")
