"""Evaluations over the real simulator process (Zenoh, lockstep), γ choice, and the CLI contracts."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from rvc_bt.cli import main
from rvc_bt.errors import UsageError
from rvc_bt.evaluation.contact_eval import evaluate_contact
from rvc_bt.evaluation.gamma_choice import ContactTrace, choose_gamma, load_traces, save_traces
from rvc_bt.evaluation.tip_eval import evaluate_tip
from rvc_bt.perception.calibration import CameraRobotCalibration

STAT_KEYS = {"median", "mean", "p95", "max"}


def test_eval_tip_one_procedure_meets_the_target() -> None:
    summary = evaluate_tip(1, 9001, waypoints=1)
    assert summary["frames"] > 100
    assert set(summary["error_px"]) >= STAT_KEYS
    assert summary["error_px"]["median"] <= 0.5
    assert summary["error_px_working_band"]["n"] > 0
    # every scored frame was timed; the 2 ms budget itself is timed by `make bench-micro`
    assert summary["frame_ms"]["n"] == summary["frames"] and summary["frame_ms"]["median"] > 0.0


def test_eval_contact_counts_add_up() -> None:
    summary = evaluate_contact(1, 9002)
    assert summary["runs"] == 1 and set(summary["overshoot_um"]) >= STAT_KEYS
    run = summary["per_run"][0]
    detected = run["fired"] and not run["false_contact"]
    assert summary["device_errors"] == 0
    assert summary["false_contacts"] + summary["missed"] + int(detected) == 1
    assert summary["ncc_ms"]["n"] > 0 and summary["ncc_ms"]["median"] > 0.0  # timed by make bench-micro


def _trace(seed: int, pre: list[float], post: list[float]) -> ContactTrace:
    return ContactTrace(seed, tuple(pre + post), tuple([False] * len(pre) + [True] * len(post)),
                        tuple([0.0] * len(pre) + [3.0 * (i + 1) for i in range(len(post))]))


def test_gamma_between_noise_and_contact_when_they_separate() -> None:
    traces = [_trace(1, [0.01, 0.02], [0.08, 0.2]), _trace(2, [0.03, math.nan], [0.06, 0.3])]
    choice = choose_gamma(traces, within_um=3.0)
    assert choice.separates and choice.margin == pytest.approx(0.06 - 0.03)
    assert 0.03 < choice.gamma < 0.06
    assert choice.fire_travel_um == (3.0, 3.0)


def test_gamma_avoids_false_contacts_when_nothing_separates() -> None:
    traces = [_trace(1, [0.01, 0.12], [0.05, 0.06]), _trace(2, [0.02], [0.2])]
    choice = choose_gamma(traces, within_um=3.0)
    assert not choice.separates and choice.margin < 0
    assert choice.gamma > 0.12 and choice.fire_travel_um == (None, 3.0)


def test_traces_round_trip_and_foreign_files_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "traces.json"
    traces = [_trace(4, [0.01, math.nan], [0.1])]
    save_traces(path, traces)
    back = load_traces(path)
    assert back[0].seed == 4 and math.isnan(back[0].drops[1]) and back[0].in_contact == (False, False, True)
    bad = tmp_path / "other.json"
    bad.write_text(json.dumps({"format": "mcap?"}))
    with pytest.raises(UsageError) as e:
        load_traces(bad)
    assert str(bad) in str(e.value)


def test_cli_bad_input_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", "tip", "--runs", "0"]) == 2
    assert main(["calibrate-contact", str(tmp_path / "missing.json")]) == 2
    assert "missing.json" in capsys.readouterr().err


def test_cli_calibrate_check_refuses_a_mismatched_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "cal.json"
    CameraRobotCalibration.prior(800, 600, 136.33).save(path)
    assert main(["calibrate", "--check", str(path), "--seed", "5"]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "800x600" in err and "640x480" in err


def test_a_harness_that_cannot_reach_its_simulator_lets_the_process_exit() -> None:
    # Its Zenoh session stayed open, and `eval --connect` to a dead endpoint never exited (review, session 17).
    import subprocess
    import sys

    code = ("from rvc_bt.evaluation.harness import SimHarness\n"
            "try:\n"
            "    SimHarness(0, connect=['tcp/127.0.0.1:9'], timeout_s=1.0)\n"
            "except Exception as exc:\n"
            "    print(type(exc).__name__)\n")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout.strip() == "DeviceError", proc.stderr[-1500:]


def test_a_lowering_that_never_ran_has_no_duration() -> None:
    from rvc_bt.evaluation.contact_eval import LoweringRun
    from rvc_bt.stats import summarize

    broken = LoweringRun(seed=1, device_error=True)
    assert math.isnan(broken.duration_s)  # it counted as 0 s in the lowering-time statistic
    ran = LoweringRun(seed=2, duration_s=3.0)
    assert summarize(r.duration_s for r in (broken, ran))["n"] == 1
