"""A recording says what the trial ran with: the `--set` overrides and every skill's and condition's
parameters after them (the tree file alone no longer tells, once a run overrides it)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from rvc_bt.recording.reader import read_recording
from rvc_bt.tree.load import load_tree

ROOT = Path(__file__).resolve().parents[1]


def test_a_loaded_tree_lists_every_plugins_parameters_as_run() -> None:
    tree = load_tree(ROOT / "trees/cannulation.yaml", ["lower.speed_mm_s=0.05", "abort_retract.height_mm=0.8"])
    params = tree.parameters()
    assert params["lower"]["speed_mm_s"] == 0.05
    assert params["abort_retract"]["height_mm"] == 0.8  # the abort policy's nodes too
    assert params["insert"]["max_depth_um"] == 300.0 and params["insert"]["require_contact"] is True
    assert "cannulation" not in params  # composites carry no plugin parameters


def test_a_recording_keeps_the_overrides_and_the_parameters(tmp_path: Path) -> None:
    path = tmp_path / "nav.mcap"
    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "run", str(ROOT / "trees/navigate_only.yaml"),
                           "--seed", "21", "--set", "navigate.speed_mm_s=0.8", "--record", str(path)],
                          capture_output=True, text=True, timeout=240, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    meta = read_recording(path).meta
    assert meta["overrides"] == ["navigate.speed_mm_s=0.8"]
    assert meta["params"]["navigate"]["speed_mm_s"] == 0.8
    assert meta["params"]["navigate"]["tolerance_px"] == 0.3
