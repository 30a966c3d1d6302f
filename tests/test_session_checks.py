"""What a trial checks before anything moves: goals the tree sets, holds longer than the time budget."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rvc_bt.errors import UsageError
from rvc_bt.executive.session import _check_goal, _holds_past_budget, _tree_goals
from rvc_bt.tree.load import load_tree

TREE = """version: 1
root:
  sequence: main
  memory: true
  children:
    - skill: WaitForGoal
      name: goal
      params: {goal_px: [300, 200]}
    - skill: Hold
      name: infuse
      params: {duration_s: 90.0}
    - skill: Hold
      name: settle
      params: {duration_s: 5.0}
"""


def test_the_tree_goal_and_a_hold_past_the_budget_are_found(tmp_path: Path) -> None:
    path = tmp_path / "t.yaml"
    path.write_text(TREE)
    tree = load_tree(path)
    assert _tree_goals(tree) == [("goal", (300.0, 200.0))]
    assert _holds_past_budget(tree, 60.0) == [("infuse", 90.0)]
    assert _holds_past_budget(tree, 120.0) == []


def test_a_goal_off_the_image_or_the_veins_is_a_usage_error_naming_it() -> None:
    blank = np.full((480, 640, 3), (60, 90, 200), np.uint8)
    with pytest.raises(UsageError, match=r"^node 'goal': goal_px 700,10: off the 640x480 image$"):
        _check_goal(blank, 640, 480, (700.0, 10.0), True, "node 'goal': goal_px 700,10", "set goal_px on a vein")
    with pytest.raises(UsageError, match=r"not on a vein in the first frame.*set goal_px on a vein, or pass "
                                         r"--allow-off-vein"):
        _check_goal(blank, 640, 480, (300.0, 200.0), True, "node 'goal': goal_px 300,200", "set goal_px on a vein")
    _check_goal(blank, 640, 480, (300.0, 200.0), False, "x", "y")  # --allow-off-vein


def _one_vein() -> np.ndarray:
    import cv2

    image = np.full((480, 640, 3), (60, 90, 200), np.uint8)
    image = np.clip(image + np.random.default_rng(0).normal(0, 4, image.shape), 0, 255).astype(np.uint8)
    cv2.line(image, (0, 245), (639, 245), (40, 40, 110), 9)  # a vessel 9 px wide, centre v = 245
    return image


@pytest.mark.parametrize(("click", "expected_v"), [((320.0, 239.0), 245.0), ((320.0, 251.0), 245.0),
                                                   ((320.0, 245.0), 245.0)], ids=["above", "below", "centre"])
def test_a_goal_beside_the_vein_moves_onto_its_centreline(click: tuple[float, float], expected_v: float) -> None:
    from rvc_bt.executive.goal_picker import snap_to_vein

    snapped = snap_to_vein(_one_vein(), click)
    assert snapped is not None
    assert abs(snapped[0] - click[0]) <= 2.0 and abs(snapped[1] - expected_v) <= 1.0


def test_a_goal_on_no_vein_does_not_snap() -> None:
    from rvc_bt.executive.goal_picker import snap_to_vein

    assert snap_to_vein(_one_vein(), (320.0, 150.0)) is None
