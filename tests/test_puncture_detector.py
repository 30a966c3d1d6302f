"""The shipped puncture detector: weights load, a scripted puncture in the simulator is detected in time,
contact alone is not, bad weights files are refused by name, and a window fits the 15 ms CPU budget."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from rvc_bt.datasets.puncture import RigDriver
from rvc_bt.errors import UsageError
from rvc_bt.puncture.detector import (
    ConfirmationRule,
    PunctureDetector,
    PunctureWeightsError,
    default_weights_path,
    load_weights,
)
from sim.server import SimRig

EYE_SEED = 7  # not a training eye (those are >= 1_000_000)


def scripted_insertion(detector: PunctureDetector, seed: int, puncture: bool,
                       speed_m_s: float = 0.2e-3) -> tuple[int | None, int | None, list[float]]:
    """Lower onto a vein until truth contact, then insert (puncture=True) or hold; feed every frame.

    Returns (truth puncture frame, detector's confirmed frame, p per frame). The crop centre is the
    true tip pixel plus a fixed 1.5 px offset, standing in for the tracker's error.
    """
    rig = SimRig(seed)
    goals = rig.scene.goal_points_m()
    gx, gy, _ = goals[len(goals) // 2]
    top, _ = rig.scene.surface_height_m(float(gx), float(gy))
    drv = RigDriver(rig)
    drv.place_tip(np.array([gx, gy, top + 30e-6]))
    detector.reset()
    probs: list[float] = []
    puncture_frame: int | None = None

    def step(velocity: np.ndarray) -> str:
        nonlocal puncture_frame
        out = drv.step(velocity)
        if out.frame is not None:
            if rig.metrics.first_puncture_s is not None and puncture_frame is None:
                puncture_frame = len(probs)
            u, v = out.truth.data["tip_px"]
            probs.append(detector.update(out.frame.image, (u + 1.5, v - 1.0)).probability)
        return str(out.truth.data["needle_state"])

    for _ in range(200):
        if step(np.array([0.0, 0.0, -0.15e-3])) != "free":
            break
    if puncture:
        axis = drv.tip_axis()
        for _ in range(600):
            step(axis * speed_m_s)
            if puncture_frame is not None and len(probs) >= puncture_frame + 6:
                break
    else:
        for _ in range(60):
            step(np.zeros(3))
    return puncture_frame, detector.detected_frame, probs


@pytest.fixture(scope="module")
def detector() -> PunctureDetector:
    return PunctureDetector(rule=ConfirmationRule(threshold=0.5, confirm_frames=2), threads=2)


def test_shipped_weights_load_with_their_training_record() -> None:
    path = default_weights_path()
    assert path.is_file() and path.stat().st_size <= 50 * 2**20
    model, summary = load_weights()
    assert not model.training
    assert len(summary["data"]["sha256"]) == 64 and summary["validation"]["clips"] > 0


def test_shipped_weights_detect_a_scripted_puncture_within_three_frames(detector: PunctureDetector) -> None:
    puncture_frame, detected, probs = scripted_insertion(detector, EYE_SEED, puncture=True)
    assert puncture_frame is not None, "the scripted insertion did not puncture the vein"
    assert detected is not None, f"no detection; p after the puncture: {probs[puncture_frame:]}"
    assert puncture_frame <= detected <= puncture_frame + 3, (puncture_frame, detected)
    assert max(probs[:puncture_frame]) < 0.5


def test_contact_without_puncture_is_not_detected(detector: PunctureDetector) -> None:
    puncture_frame, detected, probs = scripted_insertion(detector, EYE_SEED + 1, puncture=False)
    assert puncture_frame is None and detected is None, max(probs)


def test_a_missing_weights_file_is_refused_naming_it(tmp_path: Path) -> None:
    path = tmp_path / "nope.pt"
    with pytest.raises(PunctureWeightsError) as e:
        PunctureDetector(path)
    assert str(path) in str(e.value) and "not found" in str(e.value)


@pytest.mark.parametrize("content", [b"", b"\x00garbage" * 100, "truncated"], ids=["empty", "garbage", "truncated"])
def test_a_corrupt_weights_file_is_refused_naming_it(tmp_path: Path, content: bytes | str) -> None:
    path = tmp_path / "bad.pt"
    if content == "truncated":
        content = default_weights_path().read_bytes()[:5000]
    assert isinstance(content, bytes)
    path.write_bytes(content)
    with pytest.raises(PunctureWeightsError) as e:
        load_weights(path)
    assert str(path) in str(e.value) and "corrupt" in str(e.value)


def test_a_torch_file_that_is_not_puncture_weights_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "other.pt"
    torch.save({"format": "something-else", "state_dict": {}}, path)
    with pytest.raises(PunctureWeightsError) as e:
        load_weights(path)
    assert str(path) in str(e.value) and "rvc-bt-puncture" in str(e.value)
    blob = torch.load(default_weights_path(), weights_only=True)
    blob["state_dict"] = {k: v for k, v in list(blob["state_dict"].items())[1:]}
    torch.save(blob, path)
    with pytest.raises(PunctureWeightsError) as e:
        load_weights(path)
    assert "missing tensors" in str(e.value)


def test_confirmation_rule_needs_consecutive_frames() -> None:
    rule = ConfirmationRule(threshold=0.6, confirm_frames=3, certain=None)
    assert rule.first_detection(np.array([0.7, 0.7, 0.1, 0.7, 0.7, 0.9, 0.9])) == 5
    assert rule.first_detection(np.array([0.7, 0.5, 0.7])) is None
    assert ConfirmationRule(threshold=0.5, confirm_frames=1).first_detection(np.array([0.1, 0.5])) == 1
    assert ConfirmationRule().threshold == 0.9 and ConfirmationRule().confirm_frames == 2
    with pytest.raises(UsageError):
        ConfirmationRule(threshold=1.0)
    with pytest.raises(UsageError):
        ConfirmationRule(confirm_frames=0)


def test_one_certain_frame_confirms_at_once() -> None:
    # A strong pop reads p ~ 1.0 in its first frame; resting on the lower wall afterwards, p flickers.
    rule = ConfirmationRule()  # 0.9 x 2, or one frame >= 0.99
    assert rule.first_detection(np.array([0.01, 0.01, 1.0, 0.72, 0.79, 0.52, 1.0])) == 2
    assert rule.first_detection(np.array([0.01, 0.95, 0.5, 0.95, 0.98])) == 4  # the 2-frame clause
    assert ConfirmationRule(certain=None).first_detection(np.array([0.01, 1.0, 0.72, 0.79])) is None
    with pytest.raises(UsageError):
        ConfirmationRule(threshold=0.9, certain=0.8)


def test_detector_refuses_a_wrong_crop_size(detector: PunctureDetector) -> None:
    with pytest.raises(UsageError) as e:
        detector.update_crop(np.zeros((32, 32), np.uint8))
    assert "(64, 64)" in str(e.value)


def test_bench_inference_per_window(detector: PunctureDetector, benchmark: Any) -> None:
    """Per camera frame the detector runs one backbone pass (earlier frames' features are cached) and the
    GRU over the window: the per-window cost the 15 ms budget is about (2 threads), timed by
    `make bench-micro`; here it runs once and checks the reading."""
    torch.set_num_threads(2)
    crops = np.random.default_rng(0).integers(0, 255, (64, 64, 64), dtype=np.uint8)
    detector.reset()
    for i in range(8):  # fill the window so every timed call is a full one
        detector.update_crop(crops[i])
    counter = iter(range(10**9))
    reading = benchmark(lambda: detector.update_crop(crops[next(counter) % 64]))
    assert 0.0 <= reading.probability <= 1.0 and reading.inference_ms > 0.0


def test_bench_whole_uncached_window(detector: PunctureDetector, benchmark: Any) -> None:
    """All five crops through the backbone (no feature cache): for the model card."""
    torch.set_num_threads(2)
    window = torch.from_numpy(np.random.default_rng(1).integers(0, 255, (1, 5, 64, 64), dtype=np.uint8))
    with torch.no_grad():
        logits, reconstruction = benchmark(lambda: detector.model(window))
    assert logits.shape == (1,) and torch.isfinite(logits).all() and reconstruction is None


@pytest.mark.slow
def test_closed_loop_puncture_evaluation_reports_the_design_keys() -> None:
    from rvc_bt.evaluation.puncture_eval import evaluate_puncture

    summary = evaluate_puncture(2, 5100)
    for key in ("runs", "overshoot_um", "false_punctures", "missed", "double_punctures", "ok"):
        assert key in summary
    assert summary["runs"] == 2 == len(summary["per_run"])
    assert set(summary["overshoot_um"]) >= {"median", "mean", "p95", "max"}
    done = [r for r in summary["per_run"] if not r["skipped"]]
    # every run that was not skipped ends in exactly one of: stopped after the puncture, false, missed, no pop
    for r in done:
        outcomes = {"stopped after the puncture": r["detected"] and not r["false_puncture"] and r["punctured"],
                    "false": r["false_puncture"], "missed": r["missed"],
                    "no pop": not r["punctured"] and not r["detected"]}
        assert sum(map(bool, outcomes.values())) == 1, (outcomes, r)
        assert r["missed"] == (r["punctured"] and not r["detected"])
    assert summary["false_punctures"] == sum(r["false_puncture"] for r in done)
    assert summary["missed"] == sum(r["missed"] for r in done)
    # delays count from the first frame that shows the puncture, as the held-out evaluation does: a
    # detection on that frame is 0 (it read 1); a false puncture has none (it read -1)
    for r in done:
        stopped_after = r["detected"] and not r["false_puncture"] and r["punctured"]
        assert (r["detect_delay_frames"] is not None) == stopped_after, r
        if stopped_after:
            assert 0 <= r["detect_delay_frames"] <= 3, r
