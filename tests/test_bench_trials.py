"""`bench_trials` on two seeds (parallel `rvc-bt run`s) and the latency probe on one cannulation."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from rvc_bt.bench.trials import bench_trials, trials_table
from rvc_bt.errors import UsageError

ROOT = Path(__file__).resolve().parents[1]

# Emulates run_trial's attach hook (which the lead adds) for the LatencyProbe.
LATENCY = r"""
import json, sys
from pathlib import Path
import rvc_bt.executive.session as session
from rvc_bt.bench.latency import LatencyProbe
from rvc_bt.tree.load import load_tree
probe = LatencyProbe()
Base = session.Executive
class Hooked(Base):
    def __init__(self, root, link, robot, pipeline, snapshots, entries, **kw):
        super().__init__(root, link, robot, pipeline, snapshots, entries,
                         on_tick=probe.attach(link, pipeline.context, snapshots.trial_id), **kw)
session.Executive = Hooked
session.run_trial(session.TrialOptions(tree=load_tree(Path(sys.argv[1]), []), seed=int(sys.argv[2])))
print(json.dumps(probe.summary()))
"""


def test_two_trial_bench_writes_every_trial_and_the_design_keys(tmp_path: Path) -> None:
    summary = bench_trials(2, 21, ROOT / "trees/navigate_only.yaml", None, tmp_path, workers=2, progress=False)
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


def test_bench_rejects_a_missing_tree(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="not found"):
        bench_trials(1, 0, tmp_path / "none.yaml", None, tmp_path)


def test_latency_probe_times_frames_to_commands_with_and_without_the_cnn() -> None:
    proc = subprocess.run([sys.executable, "-c", LATENCY, "trees/cannulation.yaml", "5"], cwd=ROOT,
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    plain, cnn = out["frame_to_command_ms"], out["frame_to_command_cnn_ms"]
    assert plain["n"] > 100 and 0 < plain["median"] < 33.0  # one frame period
    assert cnn["n"] >= 5 and cnn["median"] > plain["median"]  # an inference costs time
    print(json.dumps(out))
