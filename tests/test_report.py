"""`rvc-bt report` and `rvc-bt replay --at` on a real recorded cannulation (the recorder attached to the
executive as `run_trial`'s attach hook will do it), and the figures' numbers against the run summary."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

from rvc_bt.recording import read_recording
from rvc_bt.report.series import trial_series

ROOT = Path(__file__).resolve().parents[1]

# One recorded trial through run_trial's attach hook (what `rvc-bt run --record` does).
RECORD = r"""
import json, sys
from pathlib import Path
import rvc_bt.executive.session as session
from rvc_bt.recording.attach import RecordingAttachment
from rvc_bt.tree.load import load_tree
tree, seed, out = sys.argv[1], int(sys.argv[2]), Path(sys.argv[3])
attach = RecordingAttachment(out, {"seed": seed, "tree": tree})
res = session.run_trial(session.TrialOptions(tree=load_tree(Path(tree), []), seed=seed, attach=attach))
attach.close({"status": res.outcome.status, **res.metrics})
print(json.dumps(res.metrics))
"""


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("rec") / "seed5.mcap"
    proc = subprocess.run([sys.executable, "-c", RECORD, "trees/cannulation.yaml", "5", str(path)], cwd=ROOT,
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return path, json.loads(proc.stdout.strip().splitlines()[-1])


def test_report_numbers_match_the_run_summary(recorded: tuple[Path, dict]) -> None:
    path, metrics = recorded
    s = trial_series(read_recording(path))
    assert s.source == "truth" and s.goal_px is not None
    assert {"contact", "contact_detected", "navigated_detected"} <= set(s.events)
    if metrics["contact_overshoot_um"] is not None:
        assert s.overshoot_um("contact") == pytest.approx(metrics["contact_overshoot_um"], abs=1e-6)
    if metrics["puncture_overshoot_um"] is not None:
        assert s.overshoot_um("puncture") == pytest.approx(metrics["puncture_overshoot_um"], abs=1e-6)
    phases = set(s.phase)
    assert {"navigate", "lower"} <= phases


def test_report_command_writes_figures_and_a_comparison(recorded: tuple[Path, dict], tmp_path: Path) -> None:
    path, metrics = recorded
    copy = tmp_path / "again.mcap"
    copy.write_bytes(path.read_bytes())
    out = tmp_path / "report"
    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "report", str(path), str(copy), "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for name in ("seed5_trial.png", "seed5_scores.png", "again_trial.png", "comparison.png"):
        image = cv2.imread(str(out / name))
        assert image is not None and image.shape[0] > 300 and image.std() > 10, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stats"]["trials"] == 2
    xy = summary["stats"]["xy_error_um"]
    assert xy["n"] == 2 and xy["median"] == pytest.approx(metrics["xy_error_um"], abs=1e-6)


def test_replay_prints_the_tree_at_a_time(recorded: tuple[Path, dict]) -> None:
    path, _ = recorded
    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "replay", str(path), "--at", "0.5", "--at", "60"],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    early, late = proc.stdout.split("--- t = 60.00 s ---")
    assert "navigate [Navigate] RUNNING" in early
    assert "cannulation [Sequence] SUCCESS" in late or "cannulation [Sequence] FAILURE" in late


def test_report_of_a_missing_recording_is_bad_input(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "report", str(tmp_path / "nope.mcap"), "--out",
                           str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "nope.mcap" in proc.stderr


@pytest.mark.parametrize(("flags", "words"), [
    (["--speed", "nan"], "--speed nan"),
    (["--speed", "0"], "--speed 0"),
    (["--step", "nan"], "--step nan"),
    (["--step", "1e-9"], "would print the tree"),
    (["--at", "nan"], "--at nan"),
], ids=["speed-nan", "speed-zero", "step-nan", "step-tiny", "at-nan"])
def test_replay_refuses_bad_times_and_speeds(recorded: tuple[Path, dict], flags: list[str], words: str) -> None:
    path, _ = recorded
    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "replay", str(path), *flags], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert words in proc.stderr and "Traceback" not in proc.stderr
