"""The simulated eye scene: camera conventions, vein geometry, surface heights and goal candidates."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rvc_bt.errors import UsageError
from sim.camera_model import CameraModel
from sim.scene import GOAL_BORDER_PX, GOAL_MIN_RADIUS_M, EyeScene, make_scene
from sim.tissue import TissueParams
from sim.veins import PUSH_STIFFNESS_N_M, Vein, puncture_force_ceiling_n

SEEDS = range(8)


def straight_vein(radius_m: float = 50e-6, y_m: float = 0.0) -> Vein:
    xs = np.arange(-3e-3, 3e-3 + 1e-9, 30e-6)
    return Vein(np.column_stack([xs, np.full_like(xs, y_m)]), np.full(xs.shape, radius_m), 5e-3, 12e-6)


def test_camera_projects_x_right_y_up_from_the_view_centre() -> None:
    cam = CameraModel()
    uv = cam.project(np.array([[0.0, 0.0, 0.0], [1e-3, 0.0, 5e-3], [0.0, 1e-3, 0.0]]))
    np.testing.assert_allclose(uv[0], [319.5, 239.5])
    np.testing.assert_allclose(uv[1], [319.5 + 136.33, 239.5])
    np.testing.assert_allclose(uv[2], [319.5, 239.5 - 136.33])


def test_camera_unproject_inverts_project() -> None:
    cam = CameraModel()
    pts = np.random.default_rng(0).uniform(-2e-3, 2e-3, (20, 2))
    back = cam.unproject(cam.project(pts), z_m=1e-4)
    np.testing.assert_allclose(back[:, :2], pts, atol=1e-12)
    assert np.all(back[:, 2] == 1e-4)


def test_camera_defocus_grows_outside_the_depth_of_field() -> None:
    cam = CameraModel()
    sig = cam.defocus_sigma_px(np.array([0.0, 70e-6, 1e-3, 3e-3, 50e-3]))
    assert sig[0] == sig[1] == pytest.approx(cam.base_sigma_px)
    assert sig[1] < sig[2] < sig[3] <= sig[4] == cam.max_defocus_sigma_px


def test_camera_rejects_bad_shapes() -> None:
    with pytest.raises(UsageError, match="2 or 3"):
        CameraModel().project(np.zeros((3, 4)))


def test_same_seed_gives_an_identical_scene() -> None:
    a, b = make_scene(7), make_scene(7)
    assert a.digest() == b.digest()
    for va, vb in zip(a.veins, b.veins, strict=True):
        assert np.array_equal(va.centreline_m, vb.centreline_m)
        assert np.array_equal(va.radius_m, vb.radius_m)
    assert a.appearance == b.appearance


def test_different_seeds_give_different_eyes() -> None:
    scenes = [make_scene(s) for s in SEEDS]
    assert len({s.digest() for s in scenes}) == len(scenes)
    assert len({s.appearance.base_bgr for s in scenes}) == len(scenes)


@pytest.mark.parametrize("seed", SEEDS)
def test_vein_diameters_lie_in_60_to_120_um(seed: int) -> None:
    scene = make_scene(seed)
    assert len(scene.veins) >= 2
    for vein in scene.veins:
        assert 2 * vein.radius_m.min() >= 60e-6 and 2 * vein.radius_m.max() <= 120e-6
        spacing = np.linalg.norm(np.diff(vein.centreline_m, axis=0), axis=1)
        assert np.all((spacing > 20e-6) & (spacing < 50e-6))
        assert 2.5e-3 <= vein.puncture_force_n <= max(3e-3, puncture_force_ceiling_n(float(np.median(vein.radius_m)),
                                                                               vein.wall_thickness_m))
        assert 10e-6 <= vein.wall_thickness_m <= 15e-6


def test_wall_strengths_span_subtle_and_strong() -> None:
    forces = [v.puncture_force_n for s in range(40) for v in make_scene(s).veins]
    assert min(forces) < 3e-3 and max(forces) > 7e-3  # subtle (2.5 mN) to strong (the widest lumens, ~9 mN)


def test_the_push_stored_at_puncture_fits_inside_the_lumen() -> None:
    # F / k_series is how far the nominal tip is past the wall when it gives: the pop must land in the lumen,
    # not on the lower wall (strong walls on thin veins made the pop a double puncture).
    k = TissueParams()
    k_series = 1.0 / (1.0 / k.needle_stiffness_n_m + 1.0 / (k.vein_stiffness_n_m * (1.0 - k.vein_stiffness_spread)))
    assert pytest.approx(k_series, rel=0.01) == PUSH_STIFFNESS_N_M
    for s in range(40):
        for vein in make_scene(s).veins:
            lumen_diameter = 2.0 * (float(np.median(vein.radius_m)) - vein.wall_thickness_m)
            assert vein.puncture_force_n / k_series <= max(0.75 * lumen_diameter, 3e-3 / k_series)


def test_vein_closest_gives_lateral_distance_radius_and_segment() -> None:
    vein = straight_vein(40e-6, y_m=0.1e-3)
    d, r, k = vein.closest(np.array([0.015e-3, 0.13e-3]))
    assert d == pytest.approx(30e-6, abs=1e-12)
    assert r == pytest.approx(40e-6)
    assert vein.centreline_m[k, 0] <= 0.015e-3 <= vein.centreline_m[k + 1, 0]


def test_vein_rejects_mismatched_radius() -> None:
    with pytest.raises(UsageError, match="radius_m"):
        Vein(np.zeros((4, 2)), np.zeros(3), 1e-3, 1e-5)


def one_vein_scene(radius_m: float = 50e-6) -> EyeScene:
    return dataclasses.replace(make_scene(0), veins=(straight_vein(radius_m, y_m=0.2e-3),))


def test_surface_height_is_the_top_wall_of_the_vein() -> None:
    scene = one_vein_scene(50e-6)
    retina = float(scene.eye.retina_height_m(0.5e-3, 0.2e-3))
    z, idx = scene.surface_height_m(0.5e-3, 0.2e-3)
    assert idx == 0 and z == pytest.approx(retina + 100e-6, abs=1e-9)
    z_side, _ = scene.surface_height_m(0.5e-3, 0.2e-3 + 30e-6)  # d = 30 µm: r + sqrt(r² − d²) = 90 µm
    assert z_side == pytest.approx(float(scene.eye.retina_height_m(0.5e-3, 0.23e-3)) + 90e-6, abs=1e-9)


def test_surface_height_off_the_vein_is_the_retina() -> None:
    scene = one_vein_scene()
    z, idx = scene.surface_height_m(0.5e-3, -0.5e-3)
    assert idx is None and z == pytest.approx(float(scene.eye.retina_height_m(0.5e-3, -0.5e-3)))


def test_vein_at_reports_index_inside_and_distance_outside() -> None:
    scene = one_vein_scene(50e-6)
    assert scene.vein_at(0.0, 0.2e-3 + 20e-6) == (0, pytest.approx(20e-6))
    idx, d = scene.vein_at(0.0, 0.2e-3 + 80e-6)
    assert idx is None and d == pytest.approx(80e-6)


@pytest.mark.parametrize("seed", SEEDS)
def test_goal_candidates_lie_on_wide_veins_inside_the_image(seed: int) -> None:
    scene = make_scene(seed)
    cam = scene.camera
    goals = scene.goal_candidates_px(10, np.random.default_rng(seed))
    assert len(goals) >= 5
    for u, v in goals:
        assert GOAL_BORDER_PX <= u <= cam.width_px - 1 - GOAL_BORDER_PX
        assert GOAL_BORDER_PX <= v <= cam.height_px - 1 - GOAL_BORDER_PX
        x, y, _ = cam.unproject(np.array([u, v]))
        idx, d = scene.vein_at(x, y)
        assert idx is not None and d < 1e-9
        _, r, _ = scene.veins[idx].closest(np.array([x, y]))
        assert r >= GOAL_MIN_RADIUS_M * 0.999
        # Clear of crossings: no other vein's tube within 150 µm of the goal.
        for j, other in enumerate(scene.veins):
            if j != idx:
                d_other, r_other, _ = other.closest(np.array([x, y]))
                assert d_other - r_other > 150e-6


def test_goal_candidates_are_deterministic_for_an_rng_seed_and_spaced() -> None:
    scene = make_scene(3)
    a = scene.goal_candidates_px(6, np.random.default_rng(42))
    b = scene.goal_candidates_px(6, np.random.default_rng(42))
    assert a == b
    pts = np.array(a)
    gaps = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(len(a)) * 1e9
    assert gaps.min() >= 100e-6 * scene.camera.px_per_m - 1e-6


@pytest.mark.parametrize("seed", [0, 6])
def test_surface_height_lookup_matches_brute_force(seed: int) -> None:
    scene = make_scene(seed)
    rng = np.random.default_rng(seed)
    # Points near centrelines (where it matters) and anywhere in the view.
    near = [v.centreline_m[rng.integers(0, len(v.centreline_m), 40)] for v in scene.veins]
    pts = np.vstack([*near, rng.uniform(-2.4e-3, 2.4e-3, (200, 2))]) + rng.normal(0, 40e-6, (1, 2))
    for x, y in pts:
        retina = float(scene.eye.retina_height_m(x, y))
        best, index = retina, None
        for i, vein in enumerate(scene.veins):
            d, r, _ = vein.closest(np.array([x, y]))
            if d < r and retina + r + np.sqrt(r * r - d * d) > best:
                best, index = retina + r + np.sqrt(r * r - d * d), i
        assert scene.surface_height_m(x, y) == (pytest.approx(best, abs=1e-12), index)


def test_goal_points_lie_on_veins_running_along_the_needle_approach() -> None:
    from sim.scene import GOAL_MAX_APPROACH_ANGLE_DEG

    limit = math.cos(math.radians(GOAL_MAX_APPROACH_ANGLE_DEG)) - 1e-9
    for seed in range(6):
        scene = make_scene(seed)
        trocar_xy = np.asarray(scene.eye.trocar_m)[:2]
        for x, y, index in scene.goal_points_m():
            vein = scene.veins[int(index)]
            k = int(np.argmin(np.hypot(*(vein.centreline_m[:, :2] - (x, y)).T)))
            heading = vein.centreline_m[k + 1, :2] - vein.centreline_m[k - 1, :2]
            approach = np.array([x, y]) - trocar_xy
            cos = abs(heading @ approach) / (np.linalg.norm(heading) * np.linalg.norm(approach))
            angle_deg = math.degrees(math.acos(min(cos, 1.0)))
            assert cos >= limit, f"seed {seed}: goal ({x:.6f}, {y:.6f}) crosses the approach at {angle_deg:.0f}°"
