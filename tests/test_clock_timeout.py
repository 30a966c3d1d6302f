"""The tree's timeout runs on the executive's clock (simulated time in lockstep), not the wall clock."""

from __future__ import annotations

from dataclasses import dataclass

import py_trees
from py_trees.common import Status

from rvc_bt.tree.clock_timeout import ClockTimeout


@dataclass
class Clocked:
    now_s: float = 0.0


class Forever(py_trees.behaviour.Behaviour):
    def __init__(self) -> None:
        super().__init__("forever")
        self.ended: list[Status] = []

    def update(self) -> Status:
        return Status.RUNNING

    def terminate(self, new_status: Status) -> None:
        self.ended.append(new_status)


def test_timeout_follows_the_context_clock() -> None:
    ctx = Clocked()
    child = Forever()
    timeout = ClockTimeout("t", child, duration_s=2.0)
    for node in timeout.iterate():
        node.setup(context=ctx)
    timeout.tick_once()
    assert timeout.status == Status.RUNNING
    ctx.now_s = 1.99
    timeout.tick_once()
    assert timeout.status == Status.RUNNING  # no wall time matters, only the context's
    ctx.now_s = 2.01
    timeout.tick_once()
    assert timeout.status == Status.FAILURE
    assert child.status == Status.INVALID and child.ended[-1] == Status.INVALID
    assert "timed out after 2.0 s" in timeout.feedback_message
