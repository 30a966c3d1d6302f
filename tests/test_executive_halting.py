"""Halting: when a guard's condition fails mid-motion, the running skill is halted and the command sent in
that same tick is zero velocity. Real py_trees and our Guard; the publisher is a small fake of our own."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import py_trees
import pytest

from rvc_bt.errors import DeviceError
from rvc_bt.executive.robot_link import RobotLink
from rvc_bt.plugins.base import Condition, Skill
from rvc_bt.transport.codec import RobotCommand, RobotState
from rvc_bt.tree.guard import Guard


@dataclass
class CapturingPublisher:
    sent: list[RobotCommand] = field(default_factory=list)

    def put(self, message: Any, **_kw: Any) -> None:
        self.sent.append(message)


@dataclass
class FakeContext:
    robot: RobotLink
    flags: dict[str, bool] = field(default_factory=lambda: {"ok": True})


class Flag(Condition):
    def check(self) -> tuple[bool, str]:
        ok = self.context.flags["ok"]
        return ok, "ok" if ok else "flag dropped"


class Creep(Skill):
    """Commands a constant velocity forever."""

    terminated: list[py_trees.common.Status]

    def start(self) -> None:
        self.terminated = []

    def step(self) -> py_trees.common.Status:
        self.context.robot.command(np.full(5, 1e-4), reason="creep")
        return py_trees.common.Status.RUNNING

    def on_end(self, new_status: py_trees.common.Status) -> None:
        self.terminated.append(new_status)


def _state(seq: int) -> RobotState:
    return RobotState(seq=seq, stamp_s=seq / 60.0, q=(0.0,) * 5, dq=(0.0,) * 5, mode="ok")


def test_guard_failure_stops_motion_in_the_same_tick() -> None:
    pub = CapturingPublisher()
    robot = RobotLink(pub, 5)  # type: ignore[arg-type]
    ctx = FakeContext(robot)
    creep = Creep("creep")
    guard = Guard("guarded", [Flag("flag")], creep)
    root = py_trees.composites.Sequence("root", memory=True, children=[guard])
    for node in root.iterate():
        node.setup(context=ctx)
    for seq in range(3):
        robot.begin_tick(_state(seq))
        root.tick_once()
        robot.flush()
    assert all(np.allclose(c.dq, 1e-4) for c in pub.sent[:3])
    assert creep.status == py_trees.common.Status.RUNNING

    ctx.flags["ok"] = False
    robot.begin_tick(_state(3))
    root.tick_once()
    cmd = robot.flush()
    assert cmd is not None and cmd.seq == 3
    assert np.all(np.asarray(cmd.dq) == 0.0)  # zero velocity within the tick the guard failed
    assert creep.status == py_trees.common.Status.INVALID
    assert creep.terminated == [py_trees.common.Status.INVALID]
    assert guard.status == py_trees.common.Status.FAILURE
    assert root.status == py_trees.common.Status.FAILURE
    assert "flag dropped" in guard.feedback_message


def test_a_tick_without_a_skill_command_sends_zero() -> None:
    pub = CapturingPublisher()
    robot = RobotLink(pub, 5)  # type: ignore[arg-type]
    robot.begin_tick(_state(7))
    cmd = robot.flush()
    assert cmd is not None and cmd.seq == 7 and cmd.deadline_s > cmd.stamp_s
    assert cmd.dq == (0.0,) * 5


def test_non_finite_command_is_replaced_by_zero() -> None:
    pub = CapturingPublisher()
    robot = RobotLink(pub, 5)  # type: ignore[arg-type]
    robot.begin_tick(_state(1))
    robot.command(np.array([np.nan, 0, 0, 0, 0]))
    cmd = robot.flush()
    assert cmd is not None and cmd.dq == (0.0,) * 5


def test_setup_without_what_a_skill_requires_fails_loudly() -> None:
    class NeedsMpc(Creep):
        requires = ("robot", "mpc")

    node = NeedsMpc("needs_mpc")
    with pytest.raises(DeviceError, match="needs mpc"):
        node.setup(context=FakeContext(RobotLink(CapturingPublisher(), 5)))  # type: ignore[arg-type]
    with pytest.raises(DeviceError, match="no context"):
        node.setup()


class Faulty(Skill):
    def start(self) -> None:
        self.ticks = 0

    def step(self) -> py_trees.common.Status:
        self.ticks += 1
        if self.ticks == 2:
            raise ValueError("broken detector")
        self.context.robot.command(np.full(5, 1e-4))
        return py_trees.common.Status.RUNNING


class RaisingCondition(Condition):
    def check(self) -> tuple[bool, str]:
        raise RuntimeError("sensor exploded")


def test_a_skill_that_raises_fails_with_zero_velocity_instead_of_crashing() -> None:
    pub = CapturingPublisher()
    robot = RobotLink(pub, 5)  # type: ignore[arg-type]
    skill = Faulty("faulty")
    skill.setup(context=FakeContext(robot))
    for seq in range(2):
        robot.begin_tick(_state(seq))
        skill.tick_once()
        robot.flush()
    assert skill.status == py_trees.common.Status.FAILURE
    assert "broken detector" in skill.feedback_message
    assert pub.sent[-1].dq == (0.0,) * 5


def test_a_condition_that_raises_does_not_hold() -> None:
    cond = RaisingCondition("raising")
    cond.setup(context=FakeContext(RobotLink(CapturingPublisher(), 5)))  # type: ignore[arg-type]
    cond.tick_once()
    assert cond.status == py_trees.common.Status.FAILURE
    assert "sensor exploded" in cond.feedback_message


def test_a_hold_logs_its_stop_once_not_every_tick() -> None:
    import structlog

    robot = RobotLink(CapturingPublisher(), 5)  # type: ignore[arg-type]
    with structlog.testing.capture_logs() as logs:
        for seq, action in enumerate(["hold", "hold", "hold", "move", "hold", "guard", "guard"]):
            robot.begin_tick(_state(seq))
            if action == "move":
                robot.command(np.full(5, 1e-4), reason="move")
            else:
                robot.stop(action)
            robot.flush()
    stops = [entry["reason"] for entry in logs if entry["event"] == "robot_stop"]
    assert stops == ["hold", "hold", "guard"]  # a new stop after a motion, or a new reason, is logged again
    assert robot.log.stops == 6  # every stop is still counted
