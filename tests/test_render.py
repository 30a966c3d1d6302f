"""The microscope renderer: determinism, vein widths, needle tip position, shadow, defocus, contact cues, speed."""

from __future__ import annotations

import dataclasses
from typing import Any

import cv2
import numpy as np
import pytest

from rvc_bt.errors import UsageError
from sim.render import MicroscopeRenderer, NeedleRenderState
from sim.robot_description import NeedleRobotSpec
from sim.scene import EyeScene, make_scene
from sim.veins import Vein

HOLDER, ELBOW, TIP = NeedleRobotSpec().home_points_m()
FAR = np.array([1.0, 1.0, 0.0])  # moves a needle far out of view: a frame of the retina alone


def needle_at(tip_m: np.ndarray, **kw: object) -> NeedleRenderState:
    """The home needle translated so its tip sits at `tip_m`."""
    d = np.asarray(tip_m, float) - TIP
    return NeedleRenderState(HOLDER + d, ELBOW + d, TIP + d, **kw)  # type: ignore[arg-type]


def tip_above_retina(scene: EyeScene, x_m: float, y_m: float, height_m: float) -> np.ndarray:
    return np.array([x_m, y_m, float(scene.eye.retina_height_m(x_m, y_m)) + height_m])


@pytest.fixture(scope="module")
def scene() -> EyeScene:
    return make_scene(11)


@pytest.fixture(scope="module")
def renderer(scene: EyeScene) -> MicroscopeRenderer:
    return MicroscopeRenderer(scene)


def needle_only(renderer: MicroscopeRenderer, state: NeedleRenderState, frame: int = 5) -> np.ndarray:
    """Signed difference frame − empty frame (same noise, drift): the needle and its shadow alone."""
    empty = renderer.render(needle_at(TIP + FAR), frame).astype(np.int16)
    return renderer.render(state, frame).astype(np.int16) - empty


def test_frames_are_bgr_uint8_of_the_camera_size(renderer: MicroscopeRenderer) -> None:
    img = renderer.render(needle_at(TIP), 0)
    assert img.shape == (480, 640, 3) and img.dtype == np.uint8


def test_same_seed_and_inputs_give_byte_identical_frames(scene: EyeScene) -> None:
    a, b = MicroscopeRenderer(make_scene(11)), MicroscopeRenderer(scene)
    state = needle_at(TIP - np.array([0.0, 0.0, 1.2e-3]))
    for k in (0, 1, 57):
        assert np.array_equal(a.render(state, k), b.render(state, k))
    offset = np.array([12e-6, -7e-6, 3e-6])
    assert np.array_equal(a.render(state, 3, offset), b.render(state, 3, offset))


def test_frame_index_changes_only_noise_and_drift(renderer: MicroscopeRenderer) -> None:
    state = needle_at(TIP)
    a, b = renderer.render(state, 0).astype(float), renderer.render(state, 1).astype(float)
    diff = a - b
    assert np.abs(diff).mean() > 0.5  # fresh noise
    assert np.abs(diff.mean()) < 5.0  # but the same picture


def test_different_seeds_give_different_frames() -> None:
    state = needle_at(TIP)
    a = MicroscopeRenderer(make_scene(1)).render(state, 0).astype(float)
    b = MicroscopeRenderer(make_scene(2)).render(state, 0).astype(float)
    assert np.abs(a - b).mean() > 10.0


def profile_width_px(img: np.ndarray, centre_uv: np.ndarray, normal_uv: np.ndarray, radius_px: float) -> float:
    """Width between the half-contrast crossings of the green profile across a vein."""
    s = np.arange(-3.0 * radius_px, 3.0 * radius_px + 0.01, 0.1, dtype=np.float32)
    mx = (centre_uv[0] + s * normal_uv[0]).astype(np.float32)[None, :]
    my = (centre_uv[1] + s * normal_uv[1]).astype(np.float32)[None, :]
    prof = cv2.remap(img[..., 1].astype(np.float32), mx, my, cv2.INTER_LINEAR)[0]
    outside = np.abs(s) > 1.8 * radius_px
    inside = (np.abs(s) > 0.4 * radius_px) & (np.abs(s) < 0.75 * radius_px)
    half = 0.5 * (np.median(prof[outside]) + np.median(prof[inside]))
    dark = prof < half
    centre = len(s) // 2
    right = centre + int(np.argmax(~dark[centre:]))
    left = centre - int(np.argmax(~dark[centre::-1]))

    def cross(i0: int, i1: int) -> float:  # linear interpolation of the half-level crossing
        return float(s[i0] + (half - prof[i0]) / (prof[i1] - prof[i0]) * (s[i1] - s[i0]))

    return cross(right - 1, right) - cross(left + 1, left)


@pytest.mark.parametrize("radius_um", [30.0, 45.0, 60.0])
def test_a_straight_vein_measures_its_width(radius_um: float) -> None:
    base = make_scene(4)
    xs = np.arange(-3e-3, 3e-3, 30e-6)
    vein = Vein(np.column_stack([xs, 0.3e-3 + 0.1 * xs]), np.full(xs.shape, radius_um * 1e-6), 5e-3, 12e-6)
    r = MicroscopeRenderer(dataclasses.replace(base, veins=(vein,)))
    img = r.background()
    cam = base.camera
    direction = np.array([1.0, -0.1]) / np.hypot(1.0, 0.1)  # image direction of the vein (v grows down)
    normal = np.array([-direction[1], direction[0]])
    for x in (-1e-3, 0.0, 1.2e-3):
        uv = cam.project(np.array([x, 0.3e-3 + 0.1 * x]))
        width = profile_width_px(img, uv, normal, radius_um * 1e-6 * cam.px_per_m)
        assert width == pytest.approx(2 * radius_um * 1e-6 * cam.px_per_m, abs=1.5)


@pytest.mark.parametrize("seed", [0, 5, 9])
def test_generated_veins_measure_their_width_at_goal_points(seed: int) -> None:
    scene = make_scene(seed)
    img = MicroscopeRenderer(scene).background()
    cam = scene.camera
    for u, v in scene.goal_candidates_px(4, np.random.default_rng(0)):
        x, y, _ = cam.unproject(np.array([u, v]))
        idx, _ = scene.vein_at(x, y)
        assert idx is not None
        vein = scene.veins[idx]
        _, r_m, k = vein.closest(np.array([x, y]))
        h = vein.heading_at(k)
        normal = np.array([-h[1], -h[0]])  # image normal of world heading (hx, hy) -> (hx, -hy)
        width = profile_width_px(img, np.array([u, v]), normal, r_m * cam.px_per_m)
        assert width == pytest.approx(2 * r_m * cam.px_per_m, abs=1.5)


@pytest.mark.parametrize("tip_xy_mm", [(0.3, 0.1), (1.0, -0.6), (-0.4, 0.5)])
def test_tip_pixel_lies_where_the_camera_projects_it(renderer: MicroscopeRenderer, scene: EyeScene,
                                                     tip_xy_mm: tuple[float, float]) -> None:
    tip = tip_above_retina(scene, tip_xy_mm[0] * 1e-3, tip_xy_mm[1] * 1e-3, 40e-6)
    diff = needle_only(renderer, needle_at(tip))
    needle_mask = diff[..., 0] > 25  # the grey needle is far brighter than the fundus in blue
    vs, us = np.nonzero(needle_mask)
    far = int(np.argmax(us))  # the tip segment points +X: its end is the right-most needle pixel
    u_tip, v_tip = scene.camera.project(tip)
    assert abs(us[far] - u_tip) <= 1.0 and abs(vs[far] - v_tip) <= 1.0


@pytest.mark.parametrize("yaw_deg", [-35.0, 20.0, 160.0])
def test_tip_pixel_of_a_turned_needle(renderer: MicroscopeRenderer, scene: EyeScene, yaw_deg: float) -> None:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    tip = tip_above_retina(scene, 0.2e-3, -0.3e-3, 30e-6)
    state = NeedleRenderState(tip + turn @ (HOLDER - TIP), tip + turn @ (ELBOW - TIP), tip)
    mask = needle_only(renderer, state)[..., 0] > 25
    vs, us = np.nonzero(mask)
    direction = np.array([c, -s])  # the tip segment's image direction (v grows downwards)
    far = int(np.argmax(us * direction[0] + vs * direction[1]))
    u_tip, v_tip = scene.camera.project(tip)
    assert np.hypot(us[far] - u_tip, vs[far] - v_tip) <= 1.5


def shadow_offset_px(renderer: MicroscopeRenderer, scene: EyeScene, height_m: float) -> float:
    """Mean distance from the tip segment's axis to the shadow darkening next to it."""
    tip = tip_above_retina(scene, 0.6e-3, 0.0, height_m)
    diff = needle_only(renderer, needle_at(tip))
    needle = cv2.dilate((diff[..., 0] > 8).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    dark = np.clip(-diff.sum(axis=2).astype(float), 0, None)
    dark[needle] = 0.0
    u_tip, v_tip = scene.camera.project(tip)
    cols = slice(int(u_tip) - 100, int(u_tip) + 1)
    vs = np.arange(480, dtype=float)[:, None]
    weight = dark[:, cols]
    assert weight.sum() > 100.0, "no shadow found next to the needle"
    return float((np.abs(vs - v_tip) * weight).sum() / weight.sum())


def test_shadow_offset_grows_with_height(renderer: MicroscopeRenderer, scene: EyeScene) -> None:
    offsets = [shadow_offset_px(renderer, scene, h) for h in (30e-6, 250e-6, 600e-6)]
    assert offsets[0] < offsets[1] < offsets[2]
    light = np.hypot(*scene.appearance.light_offset_per_height)
    assert offsets[2] - offsets[0] > 0.3 * light * 570e-6 * scene.camera.px_per_m


def test_shadow_meets_the_tip_when_touching(renderer: MicroscopeRenderer, scene: EyeScene) -> None:
    tip = tip_above_retina(scene, 0.6e-3, 0.0, 0.0)
    diff = needle_only(renderer, needle_at(tip))
    u, v = (round(c) for c in scene.camera.project(tip))
    light = np.asarray(scene.appearance.light_offset_per_height)
    step = np.array([light[0], -light[1]]) / np.linalg.norm(light)  # image direction the shadow falls
    pu, pv = round(u - 6 + 4 * step[0]), round(v + 4 * step[1])
    assert diff[pv - 1:pv + 2, pu - 1:pu + 2].sum() < -30  # darker right next to the tip, on the light side


def gradient_energy(img: np.ndarray) -> float:
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1)
    return float(np.mean(gx * gx + gy * gy))


def test_shaft_far_above_focus_is_blurrier_than_the_tip(renderer: MicroscopeRenderer, scene: EyeScene) -> None:
    tip = tip_above_retina(scene, 0.8e-3, 0.0, 20e-6)
    state = needle_at(tip)
    diff = needle_only(renderer, state)[..., 0].astype(np.float32)
    cam = scene.camera
    mid_tip = cam.project(0.5 * (state.elbow_m + state.tip_m))
    shaft_point = state.elbow_m + (state.holder_m - state.elbow_m) * (2.5e-3 / 30e-3)  # 2.5 mm up the shaft
    assert shaft_point[2] > 2.5e-3  # well out of focus
    mid_shaft = cam.project(shaft_point)

    def window(c: np.ndarray) -> np.ndarray:
        u, v = int(c[0]), int(c[1])
        return diff[v - 20:v + 21, u - 20:u + 21]

    assert window(mid_shaft).max() > 10  # the shaft is there, just blurred
    assert gradient_energy(window(mid_tip)) > 10.0 * gradient_energy(window(mid_shaft))


def test_indentation_darkens_the_vein_in_proportion_to_depth(renderer: MicroscopeRenderer,
                                                             scene: EyeScene) -> None:
    u, v = scene.goal_candidates_px(1, np.random.default_rng(3))[0]
    x, y, _ = scene.camera.unproject(np.array([u, v]))
    z, idx = scene.surface_height_m(x, y)
    assert idx is not None
    means = []
    for depth in (0.0, 30e-6, 80e-6):
        state = needle_at(np.array([x, y, z - depth]), indentation=(idx, x, y, depth) if depth else None)
        img = renderer.render(state, 9).astype(float)
        means.append(img[int(v) - 3:int(v) + 4, int(u) + 3:int(u) + 10].mean())  # just beyond the tip
    assert means[0] > means[1] > means[2]


def test_tip_in_lumen_hides_the_last_tens_of_micrometres(renderer: MicroscopeRenderer, scene: EyeScene) -> None:
    tip = tip_above_retina(scene, 0.3e-3, 0.3e-3, 20e-6)
    u, v = scene.camera.project(tip)
    outside = needle_only(renderer, needle_at(tip))[..., 0]
    inside = needle_only(renderer, needle_at(tip, tip_in_lumen=True))[..., 0]
    hidden_cols = slice(int(u) - 4, int(u) + 1)  # the last ~35 µm
    rows = slice(int(v) - 2, int(v) + 3)
    assert inside[rows, hidden_cols].sum() < 0.5 * outside[rows, hidden_cols].sum()
    visible_cols = slice(int(u) - 40, int(u) - 20)  # 150-300 µm behind the tip: unchanged
    assert np.array_equal(inside[rows, visible_cols], outside[rows, visible_cols])


def test_retina_offset_moves_the_eye_not_the_needle(renderer: MicroscopeRenderer, scene: EyeScene) -> None:
    shift_px = 10
    offset = np.array([shift_px / scene.camera.px_per_m, 0.0, 0.0])
    still, moved = renderer.background(), renderer.background(offset)
    assert np.array_equal(moved[:, shift_px:], still[:, :-shift_px])
    state = needle_at(tip_above_retina(scene, 0.3e-3, 0.0, 40e-6))
    a, b = renderer.render(state, 4), renderer.render(state, 4, offset)
    u, v = (int(c) for c in scene.camera.project(state.tip_m))
    cols = slice(u - 60, u - 20)
    # The needle is the brightest thing in blue in every column it crosses, at the same row either way.
    assert np.array_equal(np.argmax(a[:, cols, 0], axis=0), np.argmax(b[:, cols, 0], axis=0))
    assert np.all(np.abs(np.argmax(a[:, cols, 0], axis=0) - v) <= 1)
    assert not np.array_equal(a, b)


def test_sub_pixel_offset_interpolates_between_pixels(renderer: MicroscopeRenderer, scene: EyeScene) -> None:
    half = np.array([0.5 / scene.camera.px_per_m, 0.0, 0.0])
    one = np.array([1.0 / scene.camera.px_per_m, 0.0, 0.0])
    a, b, c = (renderer.background(o).astype(float) for o in (None, half, one))
    np.testing.assert_allclose(b[:, 2:-2], 0.5 * (a[:, 2:-2] + c[:, 2:-2]), atol=1.01)


def test_large_offsets_still_shift_the_eye(renderer: MicroscopeRenderer, scene: EyeScene) -> None:
    shift_px = 90  # beyond the precomputed margin: the slower warp path
    still = renderer.background()
    moved = renderer.background(np.array([0.0, -shift_px / scene.camera.px_per_m, 0.0]))  # eye moves down
    assert np.array_equal(moved[shift_px:], still[:-shift_px])


def test_bad_inputs_are_rejected(renderer: MicroscopeRenderer) -> None:
    with pytest.raises(UsageError, match="retina_offset_m"):
        renderer.render(needle_at(TIP), 0, np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(UsageError, match="tip_m"):
        renderer.render(NeedleRenderState(HOLDER, ELBOW, np.array([0.0, np.inf, 0.0])), 0)
    with pytest.raises(UsageError, match="indentation vein index"):
        renderer.render(needle_at(TIP, indentation=(99, 0.0, 0.0, 1e-5)), 0)


def test_needle_out_of_view_leaves_the_retina_alone(renderer: MicroscopeRenderer) -> None:
    a = renderer.render(needle_at(TIP + FAR), 2)
    b = renderer.render(needle_at(TIP - FAR), 2)
    assert np.array_equal(a, b)


def test_needle_pointing_straight_down_draws_a_spot(renderer: MicroscopeRenderer, scene: EyeScene) -> None:
    tip = tip_above_retina(scene, 0.2e-3, 0.2e-3, 30e-6)
    up = np.array([0.0, 0.0, 1e-3])
    state = NeedleRenderState(tip + 5 * up, tip + up, tip)  # degenerate projection
    diff = needle_only(renderer, state)
    u, v = (round(float(c)) for c in scene.camera.project(tip))
    assert diff[v - 2:v + 3, u - 2:u + 3, 0].mean() > 20


def test_bench_render(renderer: MicroscopeRenderer, benchmark: Any) -> None:
    """Render time (budget 3 ms median), timed by `make bench-micro` over a descent with eye motion."""
    states = [needle_at(TIP - np.array([0.0, 0.0, 1.5e-3 * k / 60])) for k in range(60)]
    counter = iter(range(10**9))

    def one() -> np.ndarray:
        k = next(counter)
        return renderer.render(states[k % 60], k, np.array([3e-6 * np.sin(k / 9), 0.0, 0.0]))

    frame = benchmark(one)
    assert frame.shape == (renderer.camera.height_px, renderer.camera.width_px, 3) and frame.dtype == np.uint8


def test_stuck_tip_bows_the_tip_segment_sideways(renderer: MicroscopeRenderer, scene: EyeScene) -> None:
    """Elbow 8 µm lower than the unloaded needle with the tip held: the segment keeps its length by bowing
    sideways (to the side asked for); the tip pixel stays where the actual tip is."""
    from sim.render import bow_points

    tip = tip_above_retina(scene, 0.2e-3, -0.1e-3, 5e-6)
    d = tip - TIP
    length = float(np.linalg.norm(TIP - ELBOW))
    down = np.array([0.0, 0.0, 8e-6])
    pts, amp = bow_points(ELBOW + d - down, tip, length, side=1)
    assert 15e-6 < amp < 80e-6 and np.allclose(pts[-1], tip) and np.allclose(pts[0], ELBOW + d - down)
    arc = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    assert arc == pytest.approx(length, rel=2e-3)  # the bow keeps the segment's length
    assert np.all(pts[1:-1, 1] - (ELBOW + d)[1] > 0.0)  # side +1: to the left of +X, i.e. +Y
    straight = NeedleRenderState(HOLDER + d - down, ELBOW + d - down, tip)
    bowed = dataclasses.replace(straight, tip_length_m=length, bow_side=1)
    a, b = needle_only(renderer, straight)[..., 1], needle_only(renderer, bowed)[..., 1]
    u, v = (int(round(c)) for c in scene.camera.project(tip))
    assert np.abs(a - b)[v - 12:v + 13, u - 30:u - 5].sum() > 500  # the segment moved near the tip
    assert np.abs(a - b)[v - 2:v + 3, u - 1:u + 2].sum() < 0.2 * np.abs(a)[v - 2:v + 3, u - 1:u + 2].sum() + 30
    unloaded = dataclasses.replace(needle_at(tip), tip_length_m=length)
    assert np.array_equal(renderer.render(unloaded, 4), renderer.render(needle_at(tip), 4))  # free: straight


def test_a_still_needle_renders_as_if_drawn_afresh(scene: EyeScene) -> None:
    """The renderer keeps the last frame before illumination and noise for a needle that has not moved:
    the frames are byte-identical to ones drawn from scratch, and any change of input redraws."""
    cached, fresh = MicroscopeRenderer(scene), MicroscopeRenderer(scene)
    still = needle_at(tip_above_retina(scene, 0.2e-3, -0.1e-3, 5e-6))
    moved = needle_at(tip_above_retina(scene, 0.2e-3, -0.1e-3, 6e-6))
    dimpled = dataclasses.replace(still, indentation=(0, 0.2e-3, -0.1e-3, 3e-6))
    offset = np.array([2e-6, 0.0, 0.0])
    sequence = [(still, None), (still, None), (moved, None), (still, None), (still, offset), (dimpled, offset),
                (dimpled, offset)]
    for k, (state, off) in enumerate(sequence):
        fresh.render(needle_at(TIP + FAR), 0)  # something else in between: `fresh` never reuses a frame
        assert np.array_equal(cached.render(state, k, off), fresh.render(state, k, off)), k
    a, b = cached.render(still, 1), cached.render(still, 1)
    assert a is not b and np.array_equal(a, b)  # a new array each time: the caller may keep or draw on it


def test_projecting_one_point_as_floats_matches_the_array_projection(scene: EyeScene) -> None:
    cam = scene.camera
    for x_m, y_m in ((0.0, 0.0), (1.3e-3, -0.7e-3), (-2.2e-3, 1.9e-3)):
        assert cam.project_xy(x_m, y_m) == tuple(cam.project(np.array([x_m, y_m, 0.4e-3])))


@pytest.mark.parametrize("over", [True, False])
def test_a_layer_blends_into_the_frame_in_place_or_through_a_copy_alike(renderer: MicroscopeRenderer,
                                                                       over: bool) -> None:
    """`_composite` lets OpenCV write the blend into the frame's ROI view; where it cannot (a frame whose
    rows are not contiguous, here Fortran-ordered), the blend is copied in: the same pixels either way,
    touching nothing outside the layer's rectangle, clipped at the frame's edge."""
    rng = np.random.default_rng(4)
    base = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    layer = rng.integers(0, 256, (60, 90, 4 if over else 1), dtype=np.uint8)
    for x0, y0 in ((100, 200), (600, -20)):  # inside; over the right and top edges
        in_place, copied = base.copy(), np.asfortranarray(base)
        renderer._composite(in_place, layer, x0, y0, over=over)
        renderer._composite(copied, layer, x0, y0, over=over)
        assert np.array_equal(in_place, copied)
        changed = np.argwhere((in_place != base).any(axis=2))
        assert len(changed) > 0
        assert changed[:, 0].min() >= max(y0, 0) and changed[:, 0].max() < y0 + 60
        assert changed[:, 1].min() >= x0 and changed[:, 1].max() < min(x0 + 90, 640)
