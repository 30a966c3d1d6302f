"""Tip tracker: sub-pixel accuracy on rendered frames, tracking, re-acquisition, "not visible", speed."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from rvc_bt.perception.tip_tracker import TipEstimate, TipPrior, TipTracker
from sim.render import MicroscopeRenderer, NeedleRenderState
from sim.robot_description import NeedleRobotSpec
from sim.scene import make_scene


@pytest.fixture(scope="module")
def renderer() -> MicroscopeRenderer:
    return MicroscopeRenderer(make_scene(4242))


def _needle_at(dx_m: float, dy_m: float, tip_z_m: float) -> NeedleRenderState:
    """The home needle translated so its tip is at (home x + dx, dy, tip_z)."""
    holder, elbow, tip = NeedleRobotSpec().home_points_m()
    shift = np.array([dx_m, dy_m, tip_z_m - tip[2]])
    return NeedleRenderState(holder_m=holder + shift, elbow_m=elbow + shift, tip_m=tip + shift)


def _true_px(renderer: MicroscopeRenderer, needle: NeedleRenderState) -> tuple[float, float]:
    u, v = renderer.camera.project(needle.tip_m)
    return float(u), float(v)


POSES = [(dx * 1e-3, dy * 1e-3, z * 1e-3) for dx, dy, z in
         [(0.0, 0.0, 0.3), (0.6, 0.4, 0.25), (-0.8, -0.5, 0.35), (1.2, -0.9, 0.2), (-0.4, 0.2, 0.15)]]


def test_tip_error_is_subpixel_with_a_kinematic_prior(renderer: MicroscopeRenderer) -> None:
    rng = np.random.default_rng(1)
    errors = []
    for k, (dx, dy, z) in enumerate(POSES):
        needle = _needle_at(dx, dy, z)
        u, v = _true_px(renderer, needle)
        tracker = TipTracker()
        estimate = tracker.update(renderer.render(needle, k), TipPrior((u + rng.normal(0, 3), v + rng.normal(0, 3))))
        assert estimate.visible and estimate.state == "tracking"
        assert estimate.uv_px is not None
        errors.append(math.hypot(estimate.uv_px[0] - u, estimate.uv_px[1] - v))
    assert float(np.median(errors)) <= 0.5, errors
    assert max(errors) <= 1.5, errors


def test_tracks_a_moving_tip_without_a_prior(renderer: MicroscopeRenderer) -> None:
    tracker = TipTracker()
    needle = _needle_at(0.0, 0.0, 0.3e-3)
    tracker.update(renderer.render(needle, 0), TipPrior(_true_px(renderer, needle)))
    for k in range(1, 8):  # 5 px a frame to the right, prior only from the last estimate
        needle = _needle_at(k * 5 / 136.33e3, 0.0, 0.3e-3)
        estimate = tracker.update(renderer.render(needle, k))
        assert estimate.uv_px is not None
        u, v = _true_px(renderer, needle)
        assert math.hypot(estimate.uv_px[0] - u, estimate.uv_px[1] - v) <= 1.5


def test_reacquires_from_the_whole_frame_when_the_prior_is_far_off(renderer: MicroscopeRenderer) -> None:
    needle = _needle_at(0.5e-3, -0.3e-3, 0.3e-3)
    u, v = _true_px(renderer, needle)
    estimate = TipTracker().update(renderer.render(needle, 3), TipPrior((u + 120.0, v - 80.0)))
    assert estimate.state == "acquired"
    assert estimate.uv_px is not None
    assert math.hypot(estimate.uv_px[0] - u, estimate.uv_px[1] - v) <= 1.5


def test_no_needle_is_a_lost_state_not_an_exception(renderer: MicroscopeRenderer) -> None:
    tracker = TipTracker()
    estimate = tracker.update(renderer.background(), TipPrior((330.0, 240.0)))
    assert (estimate.state, estimate.uv_px, estimate.confidence, estimate.visible) == ("lost", None, 0.0, False)


@pytest.mark.parametrize("prior", [TipPrior((math.nan, 10.0)), TipPrior((300.0, 200.0), (0.0, 0.0)),
                                   TipPrior((300.0, 200.0), (math.nan, 1.0)), TipPrior((-500.0, 9000.0))],
                         ids=["nan", "zero-axis", "nan-axis", "outside"])
def test_bad_priors_fall_back_to_finding_the_tip_in_the_whole_frame(renderer: MicroscopeRenderer,
                                                                    prior: TipPrior) -> None:
    needle = _needle_at(0.0, 0.0, 0.3e-3)
    estimate = TipTracker().update(renderer.render(needle, 0), prior)
    assert estimate.state == "acquired" and estimate.uv_px is not None
    u, v = _true_px(renderer, needle)
    assert math.hypot(estimate.uv_px[0] - u, estimate.uv_px[1] - v) <= 1.5


def test_bench_per_frame_cost(renderer: MicroscopeRenderer, benchmark: Any) -> None:
    """Budget: 2 ms a frame (issue 4), timed by `make bench-micro`; here it runs once and checks the tip."""
    needle = _needle_at(0.2e-3, 0.1e-3, 0.3e-3)
    image = renderer.render(needle, 0)
    truth = _true_px(renderer, needle)
    prior = TipPrior(truth)
    tracker = TipTracker()
    estimate = benchmark(tracker.update, image, prior)
    assert estimate.uv_px is not None and math.hypot(estimate.uv_px[0] - truth[0], estimate.uv_px[1] - truth[1]) < 1.0


@pytest.mark.parametrize(("push_um", "side"), [(10.0, 1), (25.0, -1), (40.0, 1)])
def test_bowed_tip_at_contact_is_found_within_a_pixel_and_a_half(renderer: MicroscopeRenderer, push_um: float,
                                                                side: int) -> None:
    # The tip is stuck on the tissue while the elbow came down along the tip axis: the tip segment bows
    # sideways (as the simulator draws it at contact) and its last pixels run at an angle to the body.
    holder, elbow, tip = NeedleRobotSpec().home_points_m()
    shift = np.array([0.3e-3, 0.2e-3, 0.1e-3 - tip[2]])
    holder, elbow, tip = holder + shift, elbow + shift, tip + shift
    length = float(np.linalg.norm(tip - elbow))
    push = (tip - elbow) / length * push_um * 1e-6
    needle = NeedleRenderState(holder_m=holder + push, elbow_m=elbow + push, tip_m=tip, tip_length_m=length,
                               bow_side=side)
    u, v = _true_px(renderer, needle)
    kinematic = renderer.camera.project(tip + push)  # where the kinematics put the (unbent) tip
    estimate = TipTracker().update(renderer.render(needle, 2), TipPrior((float(kinematic[0]), float(kinematic[1]))))
    assert estimate.uv_px is not None
    assert math.hypot(estimate.uv_px[0] - u, estimate.uv_px[1] - v) <= 1.5


@pytest.mark.parametrize("prior_offset_px", [(0.0, 0.0), (1.5, -1.0)], ids=["exact-prior", "calibration-off"])
def test_defocused_descent_from_home_is_tracked_within_a_pixel_or_two(renderer: MicroscopeRenderer,
                                                                       prior_offset_px: tuple[float, float]) -> None:
    # 1.4 → 0.96 mm above the retina (blur σ ≈ 3.5–4.5 px), 5 px a frame across the view as in the descent
    # from home: single frames scatter by 1–3 px (the unfiltered tracker locked 18 px short on this one).
    tracker = TipTracker()
    errors = []
    for k in range(12):
        needle = _needle_at(-0.6e-3 + k * 0.04e-3, 0.2e-3 - k * 0.02e-3, 1.4e-3 - k * 0.04e-3)
        u, v = _true_px(renderer, needle)
        estimate = tracker.update(renderer.render(needle, k), TipPrior((u + prior_offset_px[0],
                                                                         v + prior_offset_px[1])))
        assert estimate.uv_px is not None
        errors.append(math.hypot(estimate.uv_px[0] - u, estimate.uv_px[1] - v))
    assert float(np.median(errors)) <= 1.5, errors
    assert max(errors) <= 2.5, errors


def _fed(tracker: TipTracker, seen: tuple[float, float], prior: tuple[float, float]) -> tuple[float, float]:
    """Push one measured tip through the tracker's offset filter (axis +u: the tip points right)."""
    estimate = TipEstimate(seen, (1.0, 0.0), 0.9, "tracking", 60.0)
    out = tracker._consistent(estimate, np.array(prior))
    assert out.uv_px is not None
    return out.uv_px


def test_a_jump_back_along_the_needle_needs_many_frames_a_jump_forward_two() -> None:
    # A lock on the bend of a bowed tip segment jumps BACK along the needle and stays there; the CNN's crop
    # then sits on the bend (a false puncture in closed loop). A pop or a skid jumps FORWARD.
    tracker = TipTracker()
    for k in range(10):
        _fed(tracker, (300.0 + k, 200.0), (300.0 + k, 200.0))
    back = [_fed(tracker, (290.0 + k, 200.0), (310.0 + k, 200.0)) for k in range(6)]
    assert all(abs(u - (310.0 + k)) < 1.0 for k, (u, _) in enumerate(back))  # held on the prediction
    late = [_fed(tracker, (296.0 + k, 200.0), (316.0 + k, 200.0)) for k in range(3)]
    assert abs(late[-1][0] - 298.0) < 0.5  # persisting long enough, it is believed (a real stuck tip)
    tracker = TipTracker()
    for k in range(10):
        _fed(tracker, (300.0 + k, 200.0), (300.0 + k, 200.0))
    first = _fed(tracker, (318.0, 200.0), (310.0, 200.0))
    second = _fed(tracker, (319.0, 200.0), (311.0, 200.0))
    assert abs(first[0] - 310.0) < 1.0 and abs(second[0] - 319.0) < 0.5  # forward: confirmed by frame two


def test_edge_fit_residuals_match_a_direct_least_squares_fit() -> None:
    """The closed-form 2×2 (centred) solution equals lstsq on the model h = c + (a + b(s − s0))Φ((s0 − s)/σ)."""
    from rvc_bt.perception.tip_kernels import _erf, edge_residuals

    rng = np.random.default_rng(3)
    s = np.arange(20.0, 53.0)
    y = 60.0 * (s < 41.3) - 0.8 * (s - 41.3) * (s < 41.3) + 5.0 + rng.normal(0.0, 2.0, s.size)
    s0, sigmas = np.array([39.0, 41.5, 44.0]), np.array([0.7, 1.5, 3.0])
    resid, coef = edge_residuals(s, y, s0, sigmas)
    for k, centre in enumerate(s0):
        for j, sigma in enumerate(sigmas):
            phi = np.array([0.5 * (1.0 + _erf(z)) for z in (centre - s) / sigma / math.sqrt(2.0)])
            design = np.column_stack([phi, (s - centre) * phi, np.ones_like(s)])
            best, rss, *_ = np.linalg.lstsq(design, y, rcond=None)
            assert coef[k, j] == pytest.approx(best[:2], rel=1e-6, abs=1e-6)
            assert resid[k, j] == pytest.approx(float(rss[0]), rel=1e-6)


def test_edge_model_erf_is_within_its_bound_of_the_exact_error_function() -> None:
    """The compiled Abramowitz–Stegun erf stays within 1.5e-7 of math.erf, odd, and 0 at 0."""
    from rvc_bt.perception.tip_kernels import _erf

    xs = np.linspace(-6.0, 6.0, 2001)
    assert max(abs(_erf(float(x)) - math.erf(float(x))) for x in xs) < 1.5e-7
    assert _erf(0.0) == 0.0 and _erf(-1.3) == -_erf(1.3)


def _poses_over_veins(seed: int) -> list[NeedleRenderState]:
    """The needle at navigation height (0.25 mm) with its tip on, beside and across the edges of veins."""
    scene = make_scene(seed)
    holder, elbow, tip = NeedleRobotSpec().home_points_m()
    poses = []
    for vein in scene.veins[:4]:
        c = vein.centreline_m
        for idx in np.linspace(2, len(c) - 3, 4).astype(int):
            d = c[idx + 1] - c[idx - 1]
            normal = np.array([-d[1], d[0]]) / np.linalg.norm(d)
            for off in (-1.2, -0.6, 0.0, 0.6, 1.2):
                xy = c[idx] + off * vein.radius_m[idx] * normal
                shift = np.array([xy[0], xy[1], 0.25e-3]) - tip
                poses.append(NeedleRenderState(holder_m=holder + shift, elbow_m=elbow + shift, tip_m=tip + shift))
    return poses


@pytest.mark.parametrize("seed", [40143, 901])
def test_a_vein_edge_under_the_tip_does_not_pull_the_estimate(seed: int) -> None:
    """Eyes where the blue channel put the tip up to 5.75 px short (a vein edge under the faint taper):
    the vein-nulled channel keeps every pose within 2 px (a bench trial landed 20 µm off this way)."""
    r = MicroscopeRenderer(make_scene(seed))
    errors = []
    for k, needle in enumerate(_poses_over_veins(seed)):
        u, v = _true_px(r, needle)
        if not (60 < u < 580 and 60 < v < 420):
            continue
        tracker, image = TipTracker(), r.render(needle, k)
        for _ in range(3):
            estimate = tracker.update(image, TipPrior((u + 1.0, v - 0.5)))
        assert estimate.uv_px is not None, (seed, k)
        errors.append(math.hypot(estimate.uv_px[0] - u, estimate.uv_px[1] - v))
    assert len(errors) >= 20
    assert max(errors) <= 2.0, sorted(errors)[-5:]
    assert float(np.percentile(errors, 95)) <= 0.9, sorted(errors)[-5:]


def test_a_held_back_jump_is_marked_as_a_prediction() -> None:
    """What the filter reports instead of a jump it does not believe yet is flagged `held`, so a consumer
    can tell a prediction from a measurement (Navigate does not settle on one)."""
    tracker = TipTracker()
    for k in range(10):
        out = tracker._consistent(TipEstimate((300.0 + k, 200.0), (1.0, 0.0), 0.9, "tracking", 60.0),
                                  np.array([300.0 + k, 200.0]))
        assert not out.held
    jump = tracker._consistent(TipEstimate((318.0, 200.0), (1.0, 0.0), 0.9, "tracking", 60.0),
                               np.array([310.0, 200.0]))
    assert jump.held and jump.uv_px is not None and abs(jump.uv_px[0] - 310.0) < 1.0
    confirmed = tracker._consistent(TipEstimate((319.0, 200.0), (1.0, 0.0), 0.9, "tracking", 60.0),
                                    np.array([311.0, 200.0]))
    assert not confirmed.held


def test_constructing_a_tracker_loads_every_compiled_loop_a_tracking_frame_uses(renderer: MicroscopeRenderer) -> None:
    """After TipTracker() no kernel gains a signature on a frame: nothing compiles in a trial's first frame."""
    from rvc_bt.perception import tip_kernels

    kernels = [tip_kernels.edge_residuals, tip_kernels.trace_ridge, tip_kernels.strip_maps,
               tip_kernels.column_medians, tip_kernels.median_of, tip_kernels.ridge_centre_line]
    tracker = TipTracker()
    before = [len(k.signatures) for k in kernels]
    assert all(before), "warm_up left a kernel unloaded"
    for k, (dx, dy, z) in enumerate(POSES):
        needle = _needle_at(dx, dy, z)
        assert tracker.update(renderer.render(needle, k), TipPrior(_true_px(renderer, needle))).visible
    assert [len(k.signatures) for k in kernels] == before


def test_a_crossing_found_at_the_search_start_stays_between_its_two_samples() -> None:
    from rvc_bt.perception.tip_tracker import _half_crossing

    height = np.full(81, 10.0, np.float32)  # body level 10: the threshold at half is 5
    prior = 50
    start = prior - 10
    height[start - 1], height[start] = 4.0, 4.05  # already below where the search starts, nearly level
    height[start - 2] = 6.0  # the edge: from 6 (above 5) to 4 (below) between start-2 and start-1
    found = _half_crossing(height, prior, 0.5)
    assert found is not None
    index, level = found
    assert level == 10.0
    # on the edge behind the start, not where the line through the two samples below crosses 5 (~20 later)
    assert index == pytest.approx(start - 2 + 0.5)
    # A dip under way at the start (a vein under the body) with the tip's edge ahead: the edge ahead.
    height[start + 1:start + 4] = 10.0
    height[start + 4:] = 0.0
    found = _half_crossing(height, prior, 0.5)
    assert found is not None and found[0] == pytest.approx(start + 3 + 0.5)


def test_a_still_defocused_needle_at_home_is_read_frame_after_frame_without_a_fault() -> None:
    """Eye 3 with the needle parked at home, 1.5 mm up (an executive waiting for its goal): frames 31 and 129
    once put the straight-strip crossing past the strip, and the bow follower indexed out of it. (Up there
    the blur is too wide for sub-pixel work; accuracy is for the working band, tested above.)"""
    from sim.server import SimRig

    rig = SimRig(3)
    needle = rig.robot.needle()
    tip_px = np.asarray(rig.camera.project(needle.tip_m), float)
    direction = tip_px - np.asarray(rig.camera.project(needle.elbow_m), float)
    direction /= np.linalg.norm(direction)
    prior = TipPrior((float(tip_px[0]), float(tip_px[1])), (float(direction[0]), float(direction[1])))
    tracker = TipTracker()
    seen = 0
    for _ in range(135):
        frame = rig.render_frame(0.0, 0.0)
        assert frame is not None
        seen += tracker.update(frame.image, prior).uv_px is not None
    assert seen >= 100
