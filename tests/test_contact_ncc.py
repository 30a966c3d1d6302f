"""NCC contact detector (paper eqs. 1–2): arming, the drop, γ and debounce, guards (featureless, flat, NaN)."""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
import pytest

from rvc_bt.errors import UsageError
from rvc_bt.perception.contact_ncc import NccContactDetector, NccSettings


def _frame(shift_px: float = 0.0, blur: float = 0.0, seed: int = 0) -> np.ndarray:
    """A textured BGR frame with a bright needle ending at (320 + shift, 240)."""
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.integers(40, 90, (480, 640)).astype(np.uint8), (0, 0), 2.0)
    cv2.line(img, (200, 240), (int(320 + shift_px), 240), 200, 5)
    if blur:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    return np.asarray(cv2.merge([img, img, img]), np.uint8)


def test_same_frame_gives_zero_drop_and_no_contact() -> None:
    det = NccContactDetector(NccSettings(gamma=0.1))
    armed = det.start(_frame(), (320.0, 240.0))
    assert armed.valid and armed.score0 == pytest.approx(1.0, abs=1e-4)
    reading = det.update(_frame())
    assert reading.valid and reading.drop == pytest.approx(0.0, abs=1e-4) and not reading.contact
    assert reading.peak_uv_px is not None


def test_appearance_change_drops_ncc_past_gamma() -> None:
    det = NccContactDetector(NccSettings(gamma=0.05))
    det.start(_frame(), (320.0, 240.0))
    reading = det.update(_frame(blur=3.0))
    assert reading.drop >= 0.05 and reading.contact
    assert reading.drop == pytest.approx((reading.score0 - reading.score) / reading.score0)


def test_confirm_frames_debounces() -> None:
    det = NccContactDetector(NccSettings(gamma=0.05, confirm_frames=2))
    det.start(_frame(), (320.0, 240.0))
    assert not det.update(_frame(blur=3.0)).contact
    assert det.update(_frame(blur=3.0)).contact
    assert not det.update(_frame()).contact  # back below γ: the streak restarts


def test_featureless_template_is_invalid_not_armed() -> None:
    flat = np.full((480, 640, 3), 90, np.uint8)
    det = NccContactDetector()
    reading = det.start(flat, (320.0, 240.0))
    assert not reading.valid and "featureless" in reading.reason and not det.armed
    assert not det.update(_frame()).valid


def test_flat_roi_is_no_evidence_and_no_contact() -> None:
    det = NccContactDetector(NccSettings(gamma=0.05))
    det.start(_frame(), (320.0, 240.0))
    reading = det.update(np.zeros((480, 640, 3), np.uint8))
    assert not reading.valid and math.isnan(reading.drop) and not reading.contact and det.armed


def test_update_before_start_and_roi_outside_frame() -> None:
    det = NccContactDetector()
    assert "not armed" in det.update(_frame()).reason
    assert "leaves" in det.start(_frame(), (3.0, 240.0)).reason
    assert "not finite" in det.start(_frame(), (math.nan, 240.0)).reason


@pytest.mark.parametrize("kwargs", [{"gamma": 0.0}, {"gamma": 1.5}, {"template_half_px": 1}, {"confirm_frames": 0}],
                         ids=["gamma-0", "gamma-1.5", "tiny-template", "no-confirm"])
def test_settings_are_checked(kwargs: dict[str, float]) -> None:
    with pytest.raises(UsageError):
        NccSettings(**kwargs)  # type: ignore[arg-type]


def test_bench_per_frame_cost(benchmark: Any) -> None:
    """Budget: 1 ms a frame (issue 4), timed by `make bench-micro`; here it runs once and checks the reading."""
    det = NccContactDetector()
    det.start(_frame(), (320.0, 240.0))
    frame = _frame(blur=1.0)
    reading = benchmark(det.update, frame)
    assert reading.valid and reading.drop > 0.0


def test_slow_drift_past_gamma_is_not_contact_but_a_sudden_change_is() -> None:
    """The rise check: defocus creeping up over many frames is not contact; bending within frames is."""
    settings = NccSettings(gamma=0.05, rise_frames=4, min_rise=0.06)
    det = NccContactDetector(settings)
    det.start(_frame(), (320.0, 240.0))
    drops = []
    for blur in np.linspace(0.0, 2.5, 40):  # a slow defocus drift
        reading = det.update(_frame(blur=float(blur)))
        drops.append(reading.drop)
        assert not reading.contact, f"fired on a slow drift at drop {reading.drop:.3f}"
    assert max(drops) >= settings.gamma  # the drift alone did pass γ
    fired = [det.update(_frame(shift_px=s, blur=2.5)).contact for s in (4.0, 9.0, 14.0)]
    assert any(fired)  # the needle's tip jumping (bending, skidding) within a few frames


def test_rise_check_can_be_disabled() -> None:
    det = NccContactDetector(NccSettings(gamma=0.05, min_rise=0.0))
    det.start(_frame(), (320.0, 240.0))
    assert any(det.update(_frame(blur=float(b))).contact for b in np.linspace(0.0, 2.5, 40))


def _bending_slowly(det: NccContactDetector, frames_per_px: int) -> list[bool]:
    """Arm, drift past γ by defocus, then let the tip move on by 1 px every `frames_per_px` frames (a needle
    bending at contact, seen at a lowering speed that spreads it over that many frames)."""
    det.start(_frame(), (320.0, 240.0), speed_um_per_frame=det.settings.rise_reference_um_per_frame / frames_per_px)
    for blur in np.linspace(0.0, 2.5, 40):
        assert not det.update(_frame(blur=float(blur))).contact
    return [det.update(_frame(shift_px=k / frames_per_px, blur=2.5)).contact for k in range(1, 14 * frames_per_px)]


def test_a_slower_lowering_looks_for_the_rise_over_the_same_travel() -> None:
    """At a third of the reference speed the bending's rise is spread over three times the frames: the rise
    window follows (12 frames, not 4), so the contact is still seen; without the speed it is missed."""
    settings = NccSettings(gamma=0.05, rise_frames=4, min_rise=0.06)
    assert any(_bending_slowly(NccContactDetector(settings), frames_per_px=3))
    plain = NccContactDetector(settings)
    plain.start(_frame(), (320.0, 240.0))  # no speed given: the 4-frame window of the reference speed
    for blur in np.linspace(0.0, 2.5, 40):
        plain.update(_frame(blur=float(blur)))
    assert not any(plain.update(_frame(shift_px=k / 3, blur=2.5)).contact for k in range(1, 42))


def test_a_faster_lowering_keeps_the_configured_window() -> None:
    det = NccContactDetector(NccSettings(rise_frames=4))
    det.start(_frame(), (320.0, 240.0), speed_um_per_frame=50.0)
    assert det._rise_frames == 4
    det.start(_frame(), (320.0, 240.0), speed_um_per_frame=det.settings.rise_reference_um_per_frame / 2.5)
    assert det._rise_frames == 10
