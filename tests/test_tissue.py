"""Needle–tissue physics (sim/tissue.py) on a small fake scene: one straight vein along Y at x = 0."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from rvc_bt.model.eye import EyeGeometry
from sim.tissue import TissueModel, TissueParams

RADIUS = 50e-6
WALL = 10e-6
PUNCTURE_N = 6e-3
K_NEEDLE = TissueParams().needle_stiffness_n_m


@dataclass
class FakeVein:
    centreline_m: np.ndarray
    radius_m: float = RADIUS
    puncture_force_n: float = PUNCTURE_N
    wall_thickness_m: float = WALL


@dataclass
class FakeScene:
    """Retina sphere plus one tube of radius RADIUS lying on it along the Y axis."""

    eye: EyeGeometry = field(default_factory=EyeGeometry)
    veins: list[FakeVein] = field(default_factory=lambda: [
        FakeVein(np.array([[0.0, -2e-3], [0.0, 2e-3]]))])

    def surface_height_m(self, x_m: float, y_m: float) -> tuple[float, int | None]:
        z_ret = float(self.eye.retina_height_m(x_m, y_m))
        d = abs(x_m)
        if d < RADIUS:
            z_axis = float(self.eye.retina_height_m(0.0, y_m)) + RADIUS
            return max(z_ret, z_axis + math.sqrt(RADIUS**2 - d * d)), 0
        return z_ret, None


def tissue(seed: int = 0, spread: float = 0.0) -> TissueModel:
    return TissueModel(FakeScene(), seed=seed, params=TissueParams(vein_stiffness_spread=spread))


def k_series(k_tissue: float) -> float:
    return K_NEEDLE * k_tissue / (K_NEEDLE + k_tissue)


def run(model: TissueModel, path: np.ndarray) -> list:
    return [model.step(p, stamp_s=i / 60.0) for i, p in enumerate(path)]


def vertical(x: float, z_from: float, z_to: float, step: float = 1e-6, y: float = 0.0) -> np.ndarray:
    n = round(abs(z_to - z_from) / step) + 1
    return np.stack([np.full(n, x), np.full(n, y), np.linspace(z_from, z_to, n)], axis=1)


def events_of(steps: list, kind: str) -> list:
    return [(i, e) for i, s in enumerate(steps) for e in s.events if e.type == kind]


TOP = 2 * RADIUS  # vein top above the retina at x = 0 (retina height 0 there)


def test_retina_height_of_one_point_equals_the_array_form_bit_for_bit() -> None:
    """The physics' float shortcut (`retina_height_at`) gives `retina_height_m`'s bits, out to the cup's rim."""
    eye = EyeGeometry()
    rng = np.random.default_rng(3)
    points = rng.uniform(-1.2 * eye.retina_radius_m, 1.2 * eye.retina_radius_m, (2000, 2))
    points[:5] = [(0.0, 0.0), (-0.0, 0.0), (eye.retina_radius_m, 0.0), (0.0, -eye.retina_radius_m), (1e-3, 2e-3)]
    for x, y in points:
        want = float(eye.retina_height_m(np.float64(x), np.float64(y)))
        assert eye.retina_height_at(np.float64(x), np.float64(y)) == want
        assert math.copysign(1.0, eye.retina_height_at(x, y)) == math.copysign(1.0, want)


def test_free_tip_follows_nominal() -> None:
    steps = run(tissue(), vertical(0.0, 1e-3, 0.5e-3))
    assert all(s.state == "free" and s.force_n == 0.0 for s in steps)
    np.testing.assert_allclose(steps[-1].tip_m, [0.0, 0.0, 0.5e-3])


def test_contact_on_vein_top_sticks_and_indents() -> None:
    model = tissue()
    steps = run(model, vertical(0.0, TOP + 20e-6, TOP - 20e-6, step=0.5e-6))
    contacts = events_of(steps, "contact")
    assert len(contacts) == 1
    _, event = contacts[0]
    assert event.vein == 0
    assert event.tip_m[2] == pytest.approx(TOP, abs=1e-9)
    last = steps[-1]
    assert last.state == "contact"
    k_v = model.vein_stiffness_n_m[0]
    assert last.force_n == pytest.approx(k_series(k_v) * 20e-6, rel=1e-6)
    assert last.tip_m[2] == pytest.approx(TOP - last.force_n / k_v, abs=1e-9)
    assert last.indentation is not None and last.indentation[0] == 0
    # the needle deflection (nominal − actual) is the spring share of the needle: F / k_needle
    assert (last.tip_m[2] - (TOP - 20e-6)) == pytest.approx(last.force_n / K_NEEDLE, rel=1e-6)


def test_puncture_at_threshold_then_lumen_follows_nominal() -> None:
    model = tissue()
    k_s = k_series(model.vein_stiffness_n_m[0])
    push_at_puncture = PUNCTURE_N / k_s  # 45 µm for 3 mN
    steps = run(model, vertical(0.0, TOP + 10e-6, TOP - push_at_puncture - 2e-6, step=0.25e-6))
    punctures = events_of(steps, "puncture")
    assert len(punctures) == 1
    i, event = punctures[0]
    assert event.force_n >= PUNCTURE_N
    assert event.force_n < PUNCTURE_N + k_s * 0.3e-6
    assert steps[i].state == "in_lumen" and steps[i].tip_in_lumen
    # the pop: the tip jumps from the indented wall to the nominal tip (by about F/k_needle)
    before, after = steps[i - 1].tip_m[2], steps[i].tip_m[2]
    assert before - after == pytest.approx(PUNCTURE_N / K_NEEDLE, rel=0.05)
    np.testing.assert_allclose(steps[-1].tip_m, [0.0, 0.0, TOP - push_at_puncture - 2e-6], atol=1e-9)


def test_strong_puncture_pops_further_than_subtle() -> None:
    pops = []
    for force in (1.5e-3, 6e-3):
        scene = FakeScene()
        scene.veins[0].puncture_force_n = force
        model = TissueModel(scene, seed=0, params=TissueParams(vein_stiffness_spread=0.0))
        steps = run(model, vertical(0.0, TOP + 5e-6, TOP - 90e-6, step=0.25e-6))
        i, _ = events_of(steps, "puncture")[0]
        pops.append(steps[i - 1].tip_m[2] - steps[i].tip_m[2])
    assert pops[1] > 2 * pops[0]


def test_lower_wall_then_double_puncture() -> None:
    model = tissue()
    k_s = k_series(model.vein_stiffness_n_m[0])
    lumen = RADIUS - WALL
    lower_wall_z = RADIUS - lumen
    steps = run(model, vertical(0.0, TOP + 5e-6, lower_wall_z - PUNCTURE_N / k_s - 5e-6, step=0.25e-6))
    states = [s.state for s in steps]
    order = [states.index(name) for name in ("contact", "in_lumen", "lower_wall", "through")]
    assert order == sorted(order)
    doubles = events_of(steps, "double_puncture")
    assert len(doubles) == 1
    _, event = doubles[0]
    assert event.force_n >= PUNCTURE_N and event.vein == 0
    first_wall = states.index("lower_wall")
    assert steps[first_wall].tip_m[2] == pytest.approx(lower_wall_z, abs=0.5e-6)
    assert events_of(steps, "tissue_damage") == []


def test_retraction_from_lumen_frees_the_tip() -> None:
    model = tissue()
    down = vertical(0.0, TOP + 5e-6, 45e-6, step=0.25e-6)
    up = vertical(0.0, 45e-6, TOP + 50e-6, step=0.5e-6)
    steps = run(model, np.concatenate([down, up]))
    assert any(s.state == "in_lumen" for s in steps)
    assert steps[-1].state == "free"
    assert events_of(steps, "double_puncture") == []


def test_bare_retina_push_is_damage_above_3_mN() -> None:
    model = tissue()
    x = 1e-3
    z_ret = float(EyeGeometry().retina_height_m(x, 0.0))
    k_s = k_series(model.params.retina_stiffness_n_m)
    steps = run(model, vertical(x, z_ret + 10e-6, z_ret - 3e-3 / k_s - 5e-6, step=0.25e-6))
    contact = events_of(steps, "contact")
    assert len(contact) == 1 and contact[0][1].vein is None
    assert steps[contact[0][0]].state == "retina_contact"
    damage = events_of(steps, "tissue_damage")
    assert len(damage) == 1
    i, event = damage[0]
    assert event.force_n > 3e-3
    assert steps[i - 1].force_n <= 3e-3
    assert events_of(steps, "puncture") == []


def test_light_touch_on_retina_is_not_damage() -> None:
    x = 1e-3
    z_ret = float(EyeGeometry().retina_height_m(x, 0.0))
    steps = run(tissue(), vertical(x, z_ret + 10e-6, z_ret - 10e-6, step=0.5e-6))
    assert steps[-1].state == "retina_contact" and 0 < steps[-1].force_n < 3e-3
    assert events_of(steps, "tissue_damage") == []


def test_lateral_drag_on_retina_is_damage_beyond_20_um() -> None:
    x0 = 1e-3
    eye = EyeGeometry()
    z_ret = float(eye.retina_height_m(x0, 0.0))
    press = vertical(x0, z_ret + 5e-6, z_ret - 5e-6, step=0.5e-6)
    ys = np.arange(0.0, 30e-6, 1e-6)
    drag = np.stack([np.full_like(ys, x0), ys, np.full_like(ys, z_ret - 5e-6)], axis=1)
    steps = run(tissue(), np.concatenate([press, drag]))
    damage = events_of(steps, "tissue_damage")
    assert len(damage) == 1
    i, _ = damage[0]
    dragged = steps[i].tip_m  # the tip stays stuck while the nominal drags
    assert dragged[1] == pytest.approx(0.0, abs=1e-9)
    y_at_damage = drag[i - len(press), 1]
    assert 19e-6 < y_at_damage <= 21e-6, y_at_damage
    assert steps[i - 1].state == "retina_contact" and not steps[i - 1].events


def test_off_centre_vein_contact_slides_off_without_puncture() -> None:
    d = 0.9 * RADIUS
    top = RADIUS + math.sqrt(RADIUS**2 - d * d)
    steps = run(tissue(), vertical(d, top + 5e-6, -60e-6, step=0.5e-6))
    assert events_of(steps, "puncture") == []
    contacts = events_of(steps, "contact")
    assert [e.vein for _, e in contacts] == [0, None]  # the vein wall, then the retina beside it
    sliding = [s for s in steps if s.state == "sliding"]
    assert sliding and all(abs(s.tip_m[0]) >= RADIUS - 1e-12 for s in sliding)
    assert len(events_of(steps, "tissue_damage")) == 1  # it continued into the retina


def test_deterministic_per_seed_and_stiffness_randomized() -> None:
    path = vertical(0.0, TOP + 5e-6, 0.0, step=0.5e-6)
    a = [(s.tip_m.tobytes(), s.state, s.force_n) for s in run(tissue(seed=3, spread=0.2), path)]
    b = [(s.tip_m.tobytes(), s.state, s.force_n) for s in run(tissue(seed=3, spread=0.2), path)]
    assert a == b
    ks = {tissue(seed=s, spread=0.2).vein_stiffness_n_m[0] for s in range(8)}
    k0 = TissueParams().vein_stiffness_n_m
    assert len(ks) == 8 and all(0.8 * k0 <= k <= 1.2 * k0 for k in ks)


def test_bench_step(benchmark: Any) -> None:
    """A lowering through contact and puncture, 500 steps (budget 50 µs a step), timed by `make bench-micro`."""
    path = vertical(0.0, TOP + 50e-6, 0.0, step=0.1e-6)
    steps = benchmark(lambda: run(tissue(), path))
    assert len(steps) == len(path) and any(s.events for s in steps)


def test_stuck_tip_skids_forward_along_the_axis_past_static_friction() -> None:
    model = tissue()
    axis = np.array([0.9, 0.0, -0.42])
    path = vertical(0.0, TOP + 5e-6, TOP - 30e-6, step=0.5e-6)
    steps = [model.step(p, stamp_s=i / 60.0, tip_axis=axis) for i, p in enumerate(path)]
    p = model.params
    for s in steps:
        if s.state != "contact":
            continue
        deflection = s.force_n / K_NEEDLE
        expected = min(p.skid_max_m, p.skid_fraction * max(deflection - p.stick_deflection_m, 0.0))
        assert s.skid_m == pytest.approx(expected, abs=1e-12)
        assert s.tip_m[0] == pytest.approx(expected, abs=1e-12)  # forward along +X only, y untouched
        assert s.tip_m[1] == pytest.approx(0.0, abs=1e-12)
    assert steps[-1].skid_m > 0.0  # 30 µm of push is past what the friction holds
    assert next(s for s in steps if s.state == "contact").skid_m == 0.0  # first touch: stuck


def test_bow_side_is_seeded_per_eye_and_vein() -> None:
    sides = {tissue(seed=s).step(np.array([0.0, 0.0, TOP - 1e-6]), 0.0).bow_side for s in range(20)}
    assert sides == {-1, 1}
    a, b = tissue(seed=7), tissue(seed=7)
    assert a.step(np.zeros(3), 0.0).bow_side == b.step(np.zeros(3), 0.0).bow_side


def test_retracting_over_the_vein_flank_never_builds_force_or_punctures() -> None:
    # Regression (seed 0 of `rvc-bt run`): pulling back along the needle axis over a vein's flank, the
    # undeformed surface rises under the nominal tip faster than the tip rises (flank slope 0.75 > axis
    # slope 0.47). The model used to re-contact at the undeformed surface above the tip, inventing a push
    # that grew to a puncture while the robot retracted.
    model = tissue()
    axis = np.array([0.9, 0.0, -0.42])
    axis /= np.linalg.norm(axis)
    contact = np.array([30e-6, 0.0, RADIUS + math.sqrt(RADIUS**2 - 30e-6**2)])
    n_in, n_out = 160, 240
    insert = np.stack([contact + t * axis for t in np.linspace(-40e-6, 25e-6, n_in)])
    retract = np.stack([contact + t * axis for t in np.linspace(25e-6, -100e-6, n_out)])
    steps = [model.step(p, stamp_s=i / 60.0, tip_axis=axis) for i, p in enumerate(np.vstack([insert, retract]))]
    assert max(s.force_n for s in steps[:n_in]) > 1e-3  # it did press on the vein
    back = steps[n_in:]
    assert not events_of(back, "puncture") and not events_of(steps, "puncture")
    forces = [s.force_n for s in back]
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(forces)), "force grew while retracting"
    assert back[-1].state == "free" and back[-1].force_n == 0.0


def test_a_clone_steps_without_touching_the_original() -> None:
    """SimRig.clone (pipelining) steps a copy; what a step edits in place (the contact's damage flag)
    must not reach the original, which may be published instead of the copy."""
    model = tissue()
    x = 1e-3
    z_ret = float(EyeGeometry().retina_height_m(x, 0.0))
    k_s = k_series(model.params.retina_stiffness_n_m)
    path = vertical(x, z_ret + 10e-6, z_ret - 3e-3 / k_s - 5e-6, step=0.25e-6)
    first = [model.step(p, stamp_s=i / 60.0) for i, p in enumerate(path[:60])]
    assert model.state == "retina_contact" and not events_of(first, "tissue_damage")
    before = (model.state, model._contact.damaged if model._contact else None, model._tip.copy())
    twin = model.clone()
    later = [twin.step(p, stamp_s=(60 + i) / 60.0) for i, p in enumerate(path[60:])]
    assert events_of(later, "tissue_damage") and twin._contact is not None and twin._contact.damaged
    assert (model.state, model._contact.damaged if model._contact else None) == before[:2]
    assert np.array_equal(model._tip, before[2])
    # and the original then steps exactly as the copy did
    again = [model.step(p, stamp_s=(60 + i) / 60.0) for i, p in enumerate(path[60:])]
    assert [(s.state, s.force_n, len(s.events)) for s in again] == [(s.state, s.force_n, len(s.events)) for s in later]
