"""The renderer's compiled band selection (`band_table`) and visible-box kernel, on pieces with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from sim.render_kernels import band_table, visible_box
from sim.render_tube import BlurLaw, TubePiece, piece_table

# sigma = 1 + 10·max(|q| − 0, 0) px, capped at 16: q = 0.1 is sigma 2, q = 0.2 sigma 3
LAW = BlurLaw(base_px=1.0, per_unit_px=10.0, centre=0.0, dead=0.0, cap_px=16.0)
VIEW = (-64.0, -64.0, 704.0, 544.0)


def select(pieces: list[TubePiece], lo_px: float, hi_px: float, factor: int = 1,
           view: tuple[float, float, float, float] = VIEW) -> tuple[np.ndarray, int, int, int, int, float, float]:
    table, x0, y0, w, h, reach, q_fill = band_table(
        piece_table(pieces), LAW.base_px, LAW.per_unit_px, LAW.centre, LAW.dead, LAW.cap_px, lo_px, hi_px,
        factor, *view, 2)
    return table, x0, y0, w, h, reach, float(q_fill)


def test_a_piece_is_cut_where_its_blur_leaves_the_band() -> None:
    # q rises 0 → 0.4 along x 100 → 500: sigma 1 → 5; the band [0, 3] keeps q <= 0.2, the first half
    piece = TubePiece((100.0, 200.0), (500.0, 200.0), 10.0, 10.0, q0=0.0, q1=0.4, aux0=1.0, aux1=0.0)
    table, x0, y0, w, h, reach, q_fill = select([piece], 0.0, 3.0)
    assert table.shape == (1, 13)
    p0x, _, p1x, _, r0, r1, q0, q1, aux0, aux1, cap0, cap1, _ = table[0]
    assert p0x == 100.0 and p1x == pytest.approx(300.0) and (r0, r1, aux0) == (10.0, 10.0, 1.0)
    assert (q0, q1) == (0.0, pytest.approx(0.2)) and aux1 == pytest.approx(0.5)
    assert (cap0, cap1) == (1.0, 0.0)  # the cut end loses its round cap
    assert reach == pytest.approx(3.0 * 3.0 + 2.0) and q_fill == pytest.approx(0.2)
    assert x0 <= 100 - 10 - reach and x0 + w >= 300 + 10 + reach and w % 2 == 0 and h % 2 == 0
    assert y0 <= 200 - 10 - reach and y0 + h >= 200 + 10 + reach


def test_the_blurry_band_takes_the_rest_at_its_own_scale() -> None:
    piece = TubePiece((100.0, 200.0), (500.0, 200.0), 10.0, 10.0, q0=0.0, q1=0.4)
    table, *_ = select([piece], 3.0, 1e9, factor=4)
    assert table.shape == (1, 13)
    p0x, p0y, p1x, _, r0, _, q0, q1 = table[0][:8]  # 1/4 scale: (p + 0.5)/4 − 0.5, r/4
    assert p0x == pytest.approx((300.0 + 0.5) / 4 - 0.5) and p1x == pytest.approx((500.0 + 0.5) / 4 - 0.5)
    assert p0y == pytest.approx((200.0 + 0.5) / 4 - 0.5) and r0 == pytest.approx(2.5)
    assert (q0, q1) == (pytest.approx(0.2), 0.4)


def test_a_piece_sharper_than_the_band_is_left_out_and_one_outside_the_view_clipped() -> None:
    sharp = TubePiece((100.0, 100.0), (200.0, 100.0), 5.0, 5.0, q0=0.0, q1=0.05)  # sigma <= 1.5
    assert select([sharp], 3.0, 1e9)[0].shape == (0, 13)
    leaving = TubePiece((600.0, 100.0), (800.0, 100.0), 5.0, 5.0)  # the view ends at x = 704
    table = select([sharp, leaving], 0.0, 3.0)[0]
    assert table.shape == (2, 13)
    assert table[1][2] == pytest.approx(704.0) and table[1][11] == 0.0


def test_visible_box_is_the_bounding_box_of_alpha_above_the_threshold() -> None:
    layer = np.zeros((20, 30, 4), np.float32)
    assert visible_box(layer, 0.5)[1] == 0  # nothing visible
    layer[3, 7, 3] = 0.6
    layer[11, 25, 3] = 9.0
    layer[15, 2, 0] = 9.0  # a colour channel does not count
    layer[18, 1, 3] = 0.5  # at the threshold: not above it
    assert visible_box(layer, 0.5) == (3, 12, 7, 26)


@pytest.mark.parametrize("seed", range(4))
def test_each_blur_level_box_bounds_exactly_the_pixels_that_draw_on_that_level(seed: int) -> None:
    from sim.render_kernels import blur_levels
    from sim.render_tube import STACK_SIGMAS_PX

    rng = np.random.default_rng(seed)
    n = len(STACK_SIGMAS_PX)
    sigma = rng.uniform(0.0, 24.0, (37, 53)).astype(np.float32)
    sigma[rng.uniform(size=sigma.shape) < 0.7] = 0.5  # most pixels sharp: the upper levels' boxes shrink
    sigma[5, 7], sigma[30, 40] = 1.0, 4.0  # exactly on a level: that level only
    level, lo, hi, boxes = blur_levels(sigma, n)
    expected_level = np.where(sigma < 1.0, np.maximum(sigma, 0.0),
                              np.minimum(1.0 + np.log2(np.maximum(sigma, 1e-30)), n - 1.0)).astype(np.float32)
    np.testing.assert_array_equal(level, expected_level)
    assert (lo, hi) == (int(np.floor(level.min())), int(np.ceil(level.max())))
    for k in range(n):
        rows, cols = np.nonzero(np.maximum(1.0 - np.abs(level - k), 0.0) > 0.0)
        if rows.size == 0:
            assert boxes[k, 1] == 0, f"level {k}: no pixel draws on it, box {boxes[k]}"
        else:
            assert tuple(boxes[k]) == (rows.min(), rows.max() + 1, cols.min(), cols.max() + 1), f"level {k}"


def _whole_layer_stack(layer: np.ndarray, sigma_px: np.ndarray) -> np.ndarray:
    """The blur stack without windows: every level blurred over the whole layer (what blur_variable must equal)."""
    from sim.render_kernels import accumulate_level, blur_levels
    from sim.render_tube import STACK_SIGMAS_PX, _blur_uniform

    level, lo, hi, _ = blur_levels(sigma_px, len(STACK_SIGMAS_PX))
    out = np.zeros_like(layer)
    for k in range(lo, hi + 1):
        accumulate_level(out, np.ascontiguousarray(_blur_uniform(layer, STACK_SIGMAS_PX[k])), level, k)
    return out


@pytest.mark.parametrize("seed", range(6))
def test_blurring_each_level_over_its_own_pixels_gives_the_whole_layer_result(seed: int) -> None:
    from sim.render_tube import blur_variable

    rng = np.random.default_rng(seed)
    h, w = (int(v) for v in rng.integers(30, 140, 2) * 2)
    layer = np.zeros((h, w, 4), np.float32)
    layer[h // 4: 3 * h // 4, w // 5: 4 * w // 5] = rng.uniform(0, 255, (3 * h // 4 - h // 4, 4 * w // 5 - w // 5, 4))
    # sigma rising along a diagonal from sharp to the cap, as along a defocused shaft
    yy, xx = np.mgrid[0:h, 0:w]
    sigma = (0.3 + 17.0 * ((xx / w + yy / h) / 2.0) ** rng.uniform(0.5, 2.0)).astype(np.float32)
    # OpenCV's vector loops and their scalar tails round differently, so a pixel's last float32 bit can
    # depend on where its row starts: equal to float rounding (the rendered uint8 frames are identical)
    np.testing.assert_allclose(blur_variable(layer, sigma), _whole_layer_stack(layer, sigma), rtol=1e-6, atol=1e-4)


def _signature_counts() -> dict[str, int]:
    import sim.render_kernels as kernels

    return {name: len(obj.signatures) for name, obj in vars(kernels).items() if hasattr(obj, "signatures")}


def test_a_new_renderer_has_loaded_every_compiled_loop_a_trial_uses() -> None:
    """A trial's frames (approach, contact, lumen, lower wall, through, with and without eye motion) add no
    kernel signature after construction: none of them waits for a compilation (in real time a stall)."""
    from rvc_bt.transport.codec import RobotCommand
    from sim.clock import LockstepClock
    from sim.motion import EyeMotion
    from sim.server import SimRig

    rigs = [SimRig(3), SimRig(11, EyeMotion(60e-6, 0.3))]
    before = _signature_counts()
    # the loops called from Python (helpers called only by other loops have none when those load from cache)
    entry_points = ("rasterize_tubes", "band_sigma", "shade_needle", "shade_shadow", "blur_levels",
                    "accumulate_level", "band_table", "visible_box", "clip_span")
    assert all(before[name] >= 1 for name in entry_points), before
    for rig in rigs:
        clock = LockstepClock()
        home = rig.robot.needle().tip_m
        u, v = rig.scene_info(1)["goal_candidates_px"][0]
        target = ((u - 319.5) / 136.33e3 - home[0], (239.5 - v) / 136.33e3 - home[1])
        q0 = np.array(rig.robot.q)
        states = set()
        for k in range(560):
            dx, dy = target[0] - (rig.robot.q[0] - q0[0]), target[1] - (rig.robot.q[1] - q0[1])
            aligned = abs(dx) < 2e-6 and abs(dy) < 2e-6
            dq = (float(np.clip(6 * dx, -3e-3, 3e-3)), float(np.clip(6 * dy, -3e-3, 3e-3)),
                  -0.4e-3 if aligned or k > 200 else 0.0, 0.0, 0.0)
            rig.robot.submit(RobotCommand(seq=k, stamp_s=k / 60, deadline_s=(k + 3) / 60, dq=dq, sender="t"))
            now = clock.now_s()
            clock.advance()
            rig.step(now, clock.now_s(), clock.frame_due())
            states.add(rig._physics.state)
            if rig._physics.state == "through":
                break
        assert {"contact", "in_lumen", "through"} <= states, states
    assert _signature_counts() == before
