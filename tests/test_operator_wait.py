"""Waiting for a person is not procedure time: ticks in which the running skill waits for a goal click
(`waiting_for_operator`) stay out of the time budget, and WaitForGoal's own timeout is in wall-clock
seconds (a lockstep clock runs ~10x faster than the person clicking). Real py_trees and Executive; the
device link and the context are small fakes."""

from __future__ import annotations

import time
from types import SimpleNamespace
from typing import Any

import py_trees
from executive_fakes import N_JOINTS, Commands, Link, Step

from rvc_bt.executive.robot_link import RobotLink
from rvc_bt.executive.runner import Executive
from rvc_bt.executive.snapshot import SnapshotStream
from rvc_bt.skills.wait_for_goal import WaitForGoal, WaitForGoalParams

Status = py_trees.common.Status


class Waiting(py_trees.behaviour.Behaviour):
    """Waits for a goal for `ticks` ticks (as WaitForGoal does without one), then has it."""

    def __init__(self, ticks: int) -> None:
        super().__init__("wait_for_goal")
        self.left = ticks
        self.waiting_for_operator = False

    def update(self) -> Status:
        self.left -= 1
        self.waiting_for_operator = self.left > 0
        return Status.RUNNING if self.waiting_for_operator else Status.SUCCESS


def _run(wait_ticks: int, max_duration_s: float) -> tuple[Any, list[dict[str, Any]]]:
    published: list[dict[str, Any]] = []
    robot = RobotLink(Commands(), N_JOINTS)  # type: ignore[arg-type]
    root = py_trees.composites.Sequence("procedure", memory=True,
                                        children=[Waiting(wait_ticks), Step("navigate", 10_000, None)])
    executive = Executive(root, Link(), robot, lambda _f, _s: None, SnapshotStream(root, published.append, "t", "t"),
                          dict, frame_rate_hz=30.0)  # type: ignore[arg-type]
    return executive.run(max_duration_s=max_duration_s), published


def test_the_wait_for_a_goal_stays_out_of_the_time_budget() -> None:
    outcome, _ = _run(wait_ticks=600, max_duration_s=1.0)  # 10 s of device time waiting, then a 1 s budget
    assert outcome.status == "timeout"
    assert 10.9 < outcome.duration_s < 11.2  # the wait, then the whole budget of the procedure
    assert outcome.reason.startswith("time budget of 1 s spent (not counting 10.0 s waiting for a goal)")


def test_without_a_wait_the_budget_counts_from_the_first_tick() -> None:
    outcome, _ = _run(wait_ticks=1, max_duration_s=1.0)
    assert outcome.status == "timeout"
    assert 0.99 < outcome.duration_s < 1.05
    assert outcome.reason == "time budget of 1 s spent"


def _wait_skill(timeout_s: float) -> WaitForGoal:
    skill = WaitForGoal("wait", WaitForGoalParams(timeout_s=timeout_s))
    skill.context = SimpleNamespace(goal_px=None, console_goal=lambda: None, now_s=0.0,
                                    camera=SimpleNamespace(width=640, height=480))
    return skill


def test_wait_for_goal_times_out_on_the_wall_clock_not_the_device_clock() -> None:
    skill = _wait_skill(timeout_s=0.2)
    skill.initialise()
    skill.context.now_s = 1e6  # the device clock raced ahead (lockstep): no timeout for that
    assert skill.update() == Status.RUNNING and skill.waiting_for_operator
    time.sleep(0.25)
    assert skill.update() == Status.FAILURE
    assert skill.feedback_message == "no goal within 0.2 s"
    assert not skill.waiting_for_operator


def test_wait_for_goal_is_not_waiting_once_it_has_a_goal() -> None:
    skill = _wait_skill(timeout_s=60.0)
    skill.initialise()
    assert skill.update() == Status.RUNNING and skill.waiting_for_operator
    skill.context.goal_px = (320.0, 240.0)
    skill.context.shared = {}
    assert skill.update() == Status.SUCCESS
    assert not skill.waiting_for_operator
    assert skill.context.shared["goal_px"] == [320.0, 240.0]
