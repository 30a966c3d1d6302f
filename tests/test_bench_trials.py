"""`bench_trials` on two seeds (a pool of trial workers) and the latency probe on one cannulation."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rvc_bt.bench.latency import bench_latency
from rvc_bt.bench.trials import bench_trials, trial_statistics, trials_table
from rvc_bt.errors import UsageError
from rvc_bt.recording.reader import read_recording

ROOT = Path(__file__).resolve().parents[1]

def test_two_trial_bench_writes_every_trial_and_the_design_keys(tmp_path: Path) -> None:
    summary = bench_trials(2, 21, ROOT / "trees/navigate_only.yaml", None, tmp_path, workers=2, progress=False,
                           overrides=("navigate.speed_mm_s=0.5",))
    assert summary["overrides"] == ["navigate.speed_mm_s=0.5"]
    for key in ("trials", "success_rate", "xy_error_um", "contact_overshoot_um", "puncture_overshoot_um",
                "duration_s", "double_punctures", "tissue_damage", "rcm_error_max_um", "wall_s"):
        assert key in summary, key
    per_trial = [json.loads((tmp_path / f"trial_{s}.json").read_text()) for s in (21, 22)]
    assert [t["seed"] for t in per_trial] == [21, 22]
    assert summary["success_rate"] == sum(t["outcome"] == "success" for t in per_trial) / 2
    xy = [t["xy_error_um"] for t in per_trial if t["xy_error_um"] is not None]
    assert summary["xy_error_um"]["n"] == len(xy) and summary["xy_error_um"]["max"] == pytest.approx(max(xy))
    assert summary["contact_overshoot_um"]["n"] == 0  # the navigation tree never lowers
    table = trials_table(summary)
    assert "24/24" in table and "XY error" in table
    assert json.loads((tmp_path / "bench_trials.json").read_text())["trials"] == 2
    for t in per_trial:  # recorded by default, one readable MCAP per trial, with what reproduces it
        assert t["recording"] == str(tmp_path / f"trial_{t['seed']}.mcap")
        assert t["overrides"] == ["navigate.speed_mm_s=0.5"] and t["weights"] is None  # no CNN in this tree
        recording = read_recording(Path(t["recording"]))
        assert recording.count("/rvc/robot/state") > 0
        # the worker prints warnings only, yet the trial's info lines are recorded as `rvc-bt run` records them
        assert any(line["message"].startswith("run_finished") for line in recording.series("/rvc/log"))
        meta = recording.meta
        assert meta["overrides"] == ["navigate.speed_mm_s=0.5"] and meta["rvc_bt_version"]
        assert meta["params"]["navigate"]["speed_mm_s"] == 0.5 and len(meta["tree_sha256"]) == 64


def test_a_bad_override_is_refused_before_any_worker_starts(tmp_path: Path) -> None:
    from rvc_bt.errors import TreeError

    with pytest.raises(TreeError, match="no node named 'navigat'"):
        bench_trials(1, 0, ROOT / "trees/navigate_only.yaml", None, tmp_path, overrides=("navigat.speed_mm_s=1",))
    assert not list(tmp_path.iterdir())  # nothing written, nothing started


def test_a_stuck_trial_is_a_failure_record_and_the_bench_goes_on(tmp_path: Path) -> None:
    summary = bench_trials(2, 21, ROOT / "trees/navigate_only.yaml", None, tmp_path, workers=1, record=False,
                           timeout_s=0.05, progress=False)
    assert summary["successes"] == 0 and summary["failures"] == [21, 22]
    for seed in (21, 22):  # each seed got its own (replaced) worker and its own failure file
        trial = json.loads((tmp_path / f"trial_{seed}.json").read_text())
        assert trial["status"] == "crashed" and "timed out after" in trial["reason"]


def test_bench_rejects_a_missing_tree(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="not found"):
        bench_trials(1, 0, tmp_path / "none.yaml", None, tmp_path)


def test_latency_probe_times_frames_to_commands_with_and_without_the_cnn() -> None:
    out = bench_latency(5, ROOT / "trees/cannulation.yaml")
    plain, cnn = out["frame_to_command_ms"], out["frame_to_command_cnn_ms"]
    assert plain["n"] > 100 and 0 < plain["median"] < 33.0  # one frame period
    assert cnn["n"] >= 5 and cnn["median"] > plain["median"]  # an inference costs time


def test_bench_latency_runs_three_eyes_unless_told(monkeypatch: pytest.MonkeyPatch) -> None:
    """`--trials` defaults per bench: 200 eyes for trials and soak, 3 one after another for latency (one
    trial's ~240 frames make its p99 the third-largest sample)."""
    import argparse

    import rvc_bt.bench.latency as latency
    from rvc_bt.commands import bench

    seen: list[tuple[int, int]] = []

    samples = {"n": 240, "median": 1.8, "mean": 1.9, "p95": 2.5, "p99": 3.0, "max": 4.0}

    def fake(seed: int, _tree: Path, trials: int = 1) -> dict:
        seen.append((seed, trials))
        return {"frame_to_command_ms": samples, "frame_to_command_cnn_ms": {"n": 0, "median": None}}

    monkeypatch.setattr(latency, "bench_latency", fake)
    parser = argparse.ArgumentParser()
    bench.add_arguments(parser)
    assert bench.run(parser.parse_args(["latency", "--seed", "4"])) == 0
    assert bench.run(parser.parse_args(["latency", "--trials", "7"])) == 0
    assert seen == [(4, 3), (0, 7)]
    samples = {"n": 0, "median": None}  # a bench that measured nothing failed (exit 1), whatever the trials
    assert bench.run(parser.parse_args(["latency", "--trials", "1"])) == 1
    assert parser.parse_args(["trials"]).trials is None  # resolved to DEFAULT_TRIALS by run()
    assert bench.DEFAULT_TRIALS == 200


def test_aborted_trials_do_not_count_as_fast_procedures() -> None:
    # two trials aborted at 1.7 s read "duration median 1.7" beside the 20 s target (review, session 17)
    results = [{"seed": 0, "outcome": "success", "duration_s": 8.5, "xy_error_um": 1.0},
               {"seed": 1, "outcome": "failure", "duration_s": 1.7, "xy_error_um": 3.0},
               {"seed": 2, "outcome": "success", "duration_s": 9.5, "xy_error_um": None}]
    stats = trial_statistics(results, 3)
    assert stats["duration_s"]["n"] == 2 and stats["duration_s"]["median"] == 9.0
    assert stats["duration_s_all_trials"]["n"] == 3
    assert stats["xy_error_um"]["n"] == 2  # measured where the needle landed, failed or not
    assert stats["successes"] == 2 and stats["failures"] == [1]
    assert stats["success_rate"] == pytest.approx(2 / 3)
