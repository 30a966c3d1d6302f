"""InsertUntilPuncture refuses to start without a detected contact near the tip: a protocol variant that
inserts before lowering (a reordered tree) fails at once, without motion, instead of pushing the needle
through the air until the CNN reads something as a puncture (which, with a real device and no simulator
truth, would have read SUCCESS)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import py_trees
import yaml

from rvc_bt.skills.insert_until_puncture import InsertUntilPuncture, InsertUntilPunctureParams

ROOT = Path(__file__).resolve().parents[1]
TIP_M = np.array([0.1e-3, 0.2e-3, 0.05e-3])


class Robot:
    def __init__(self) -> None:
        self.stops: list[str] = []

    def stop(self, reason: str = "") -> None:
        self.stops.append(reason)


def _skill(shared: dict, **params: object) -> tuple[InsertUntilPuncture, Robot]:
    robot = Robot()
    skill = InsertUntilPuncture("insert", InsertUntilPunctureParams(**params))  # type: ignore[arg-type]
    skill.context = SimpleNamespace(
        shared=shared, robot=robot, puncture_detector=SimpleNamespace(reset=lambda: None),
        perception=SimpleNamespace(errors=0, puncture_detected=False, puncture_probability=None),
        kinematics=lambda: SimpleNamespace(tip_m=TIP_M, tip_axis=np.array([0.0, 0.6, -0.8])))
    skill.initialise()
    return skill, robot


def test_no_contact_no_insertion() -> None:
    skill, robot = _skill({})
    assert skill.update() == py_trees.common.Status.FAILURE
    assert skill.feedback_message == "refused: no contact detected before the insertion (lower until contact first)"
    assert robot.stops == ["insert: refused"]


def test_a_tip_moved_away_from_the_contact_point_is_refused() -> None:
    skill, _ = _skill({"contact_tip_m": (TIP_M + [0.0, 80e-6, 0.0]).tolist()})
    assert skill.update() == py_trees.common.Status.FAILURE
    assert skill.feedback_message.startswith("refused: the tip is 80 µm from the detected contact point")


def test_require_contact_off_is_a_deliberate_choice() -> None:
    skill, robot = _skill({}, require_contact=False, max_depth_um=1.0)
    skill._start_m = TIP_M - skill._axis * 2e-6  # already past its 1 µm budget: ends before any MPC call
    assert skill.update() == py_trees.common.Status.FAILURE
    assert skill.feedback_message == "no puncture within 1 µm"
    assert robot.stops == []


def test_a_tree_that_inserts_before_lowering_fails_without_a_false_puncture(tmp_path: Path) -> None:
    tree = yaml.safe_load((ROOT / "trees/cannulation.yaml").read_text())
    children = tree["root"]["children"]
    names = [child.get("guard") for child in children]
    lower, insert = names.index("lower_safely"), names.index("insert_safely")
    children[lower], children[insert] = children[insert], children[lower]
    tree["abort"] = {"include": str(ROOT / "trees/abort_policy.yaml")}
    path = tmp_path / "reordered.yaml"
    path.write_text(yaml.safe_dump(tree, sort_keys=False))
    out = tmp_path / "r.json"
    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "run", str(path), "--seed", "3", "--no-record",
                           "--json", str(out)], capture_output=True, text=True, timeout=240, cwd=ROOT)
    assert proc.returncode == 1, proc.stdout + proc.stderr[-2000:]
    summary = json.loads(out.read_text())
    assert "insert: refused: no contact detected before the insertion" in summary["reason"], summary["reason"]
    assert not summary.get("puncture_detected"), summary
