"""Waiting for a person is not procedure time: ticks in which the running skill waits for a goal click
(`waiting_for_operator`) stay out of the time budget, and WaitForGoal's own timeout is in wall-clock
seconds (a lockstep clock runs ~10x faster than the person clicking). Real py_trees and Executive; the
device link and the context are small fakes."""

from __future__ import annotations

import time
from types import SimpleNamespace
from typing import Any

import cv2
import numpy as np
import py_trees
import pytest
from executive_fakes import N_JOINTS, Commands, Link, Step

from rvc_bt.executive.robot_link import RobotLink
from rvc_bt.executive.runner import Executive
from rvc_bt.executive.snapshot import SnapshotStream
from rvc_bt.skills.wait_for_goal import WaitForGoal, WaitForGoalParams
from rvc_bt.transport.codec import Goal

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
    skill.context = SimpleNamespace(goal_px=None, goal_picked=False, console_goal=lambda: None, now_s=0.0,
                                    camera=SimpleNamespace(width=640, height=480), require_vein=True,
                                    perception=SimpleNamespace(frame=None), shared={})
    return skill


def _one_vein_frame() -> Any:
    """A retina-coloured frame with one dark vessel along v ≈ 245 (what `on_a_vein` looks for)."""
    image = np.zeros((480, 640, 3), np.uint8)
    image[:] = (60, 90, 200)
    image = np.clip(image + np.random.default_rng(0).normal(0, 4, image.shape), 0, 255).astype(np.uint8)
    cv2.line(image, (0, 240), (639, 250), (40, 40, 110), 9)
    return SimpleNamespace(image=image)


def test_a_console_click_off_the_veins_is_refused_and_the_skill_keeps_waiting() -> None:
    skill = _wait_skill(timeout_s=60.0)
    skill.context.perception.frame = _one_vein_frame()
    click = [Goal(u_px=320.0, v_px=100.0, source="console", stamp_s=1.0)]
    skill.context.console_goal = lambda: click[0]
    skill.initialise()
    assert skill.update() == Status.RUNNING and skill.waiting_for_operator
    assert skill.feedback_message.startswith("click (320.0, 100.0) px is not on a vein")
    click[0] = Goal(u_px=320.0, v_px=245.0, source="console", stamp_s=2.0)  # the next click is on the vein
    assert skill.update() == Status.SUCCESS
    assert skill.context.shared["goal_px"] == [320.0, 245.0]


def test_allow_off_vein_accepts_a_click_anywhere_on_the_image() -> None:
    skill = _wait_skill(timeout_s=60.0)
    skill.context.perception.frame = _one_vein_frame()
    skill.context.require_vein = False
    skill.context.console_goal = lambda: Goal(u_px=320.0, v_px=100.0, source="console", stamp_s=1.0)
    skill.initialise()
    assert skill.update() == Status.SUCCESS
    assert skill.context.shared["goal_px"] == [320.0, 100.0]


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


def test_a_goal_beside_the_vein_is_moved_onto_it_and_the_given_one_kept() -> None:
    skill = _wait_skill(timeout_s=60.0)
    skill.context.perception.frame = _one_vein_frame()
    skill.context.goal_px = (320.0, 240.0)  # --goal, 5 px above the vessel's centre line
    skill.initialise()
    assert skill.update() == Status.SUCCESS
    u, v = skill.context.shared["goal_px"]
    assert abs(u - 320.0) <= 2.0 and 244.0 <= v <= 246.0
    assert skill.context.shared["goal_given_px"] == [320.0, 240.0]
    assert "the vein's centreline" in skill.feedback_message


def test_the_pickers_goal_is_kept_as_it_is() -> None:
    skill = _wait_skill(timeout_s=60.0)
    skill.context.perception.frame = _one_vein_frame()
    skill.context.goal_px, skill.context.goal_picked = (320.0, 240.0), True
    skill.initialise()
    assert skill.update() == Status.SUCCESS
    assert skill.context.shared["goal_px"] == [320.0, 240.0] and "goal_given_px" not in skill.context.shared


def test_a_fractional_budget_is_named_as_given() -> None:
    outcome, _ = _run(wait_ticks=1, max_duration_s=1.5)
    assert outcome.status == "timeout"
    assert outcome.reason == "time budget of 1.5 s spent"  # it read "2 s" (rounded with :.0f)


def test_a_console_click_within_the_border_margin_is_refused_and_the_skill_keeps_waiting() -> None:
    skill = _wait_skill(timeout_s=60.0)
    skill.context.perception.frame = _one_vein_frame()
    click = [Goal(u_px=630.0, v_px=249.0, source="console", stamp_s=1.0)]  # on the vein, 9 px from the border
    skill.context.console_goal = lambda: click[0]
    skill.initialise()
    assert skill.update() == Status.RUNNING and skill.waiting_for_operator  # it failed the trial before
    assert "within 20 px of its border" in skill.feedback_message, skill.feedback_message
    click[0] = Goal(u_px=320.0, v_px=245.0, source="console", stamp_s=2.0)
    assert skill.update() == Status.SUCCESS


def test_a_goal_within_the_margin_is_refused_before_anything_moves() -> None:
    from rvc_bt.errors import UsageError
    from rvc_bt.executive.session import _check_goal

    image = _one_vein_frame().image
    with pytest.raises(UsageError, match="within 20 px of its border"):
        _check_goal(image, 640, 480, (626.0, 249.0), False, "--goal 626,249", "click on a vein", 20.0)
    _check_goal(image, 640, 480, (619.0, 249.0), False, "--goal 619,249", "click on a vein", 20.0)


def test_a_signal_after_the_tick_loop_is_recorded_not_raised() -> None:
    import os
    import signal

    from rvc_bt.executive import interrupt

    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        interrupt.install()
        interrupt.take()
        interrupt.record_only()  # what run_trial does once Executive.run has returned
        os.kill(os.getpid(), signal.SIGTERM)  # raised KeyboardInterrupt here, losing the trial's summary
        time.sleep(0.05)
        assert interrupt.take()  # the request is kept for whoever asks (`--keep-console` exits on it)
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)
        interrupt._installed = False
