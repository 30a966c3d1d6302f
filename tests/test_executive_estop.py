"""An e-stop ends the trial even when no RobotOK guard is running (the infusion Hold, an unguarded Retract):
the executive stops at the first e-stopped state, so a later reset cannot let the tree move the needle on
and report SUCCESS (review, session 17). Real py_trees and Executive; the device link is a small fake."""

from __future__ import annotations

import py_trees
from executive_fakes import N_JOINTS, Commands, Link, Step

from rvc_bt.executive.robot_link import RobotLink
from rvc_bt.executive.runner import Executive
from rvc_bt.executive.snapshot import SnapshotStream
from rvc_bt.transport.codec import RobotState


class EstopAt(Link):
    """States as `Link` serves them, e-stopped from seq `engaged` to seq `reset` (released after)."""

    def __init__(self, engaged: int, reset: int) -> None:
        super().__init__()
        self.engaged, self.reset = engaged, reset

    def wait_state(self, after_seq: int, timeout_s: float, resend: object = None) -> RobotState:
        state = super().wait_state(after_seq, timeout_s, resend)
        mode = "estopped" if self.engaged <= state.seq < self.reset else ("stopped" if state.seq >= self.reset
                                                                          else "ok")
        return RobotState(seq=state.seq, stamp_s=state.stamp_s, q=state.q, dq=state.dq, mode=mode)


def test_an_estop_under_an_unguarded_skill_ends_the_trial() -> None:
    published: list[dict] = []
    root = py_trees.composites.Sequence("procedure", memory=True,
                                        children=[Step("infuse", 200, py_trees.common.Status.SUCCESS)])
    executive = Executive(root, EstopAt(engaged=30, reset=40), RobotLink(Commands(), N_JOINTS),  # type: ignore[arg-type]
                          lambda _f, _s: None, SnapshotStream(root, published.append, "t", "t"), dict,
                          frame_rate_hz=30.0)
    outcome = executive.run(max_duration_s=60.0)
    assert outcome.status == "failure", outcome  # "success" after the reset before
    assert outcome.reason.startswith("e-stop engaged (robot state seq 30)"), outcome.reason
    assert outcome.ticks < 40  # it stopped at the e-stop, not after the reset


def test_a_trial_without_an_estop_is_not_affected() -> None:
    root = py_trees.composites.Sequence("procedure", memory=True,
                                        children=[Step("infuse", 50, py_trees.common.Status.SUCCESS)])
    executive = Executive(root, EstopAt(engaged=10**6, reset=10**6), RobotLink(Commands(), N_JOINTS),  # type: ignore[arg-type]
                          lambda _f, _s: None, SnapshotStream(root, lambda _s: None, "t", "t"), dict,
                          frame_rate_hz=30.0)
    assert executive.run(max_duration_s=60.0).status == "success"


class _WaitsForAClick(py_trees.behaviour.Behaviour):
    """Waits for the operator for `ticks` ticks (as WaitForGoal does), then has its goal."""

    def __init__(self, ticks: int) -> None:
        super().__init__("goal")
        self.left = ticks
        self.waiting_for_operator = True

    def update(self) -> py_trees.common.Status:
        self.left -= 1
        self.waiting_for_operator = self.left > 0
        return py_trees.common.Status.RUNNING if self.waiting_for_operator else py_trees.common.Status.SUCCESS


def test_an_estop_while_waiting_for_the_operator_latches_and_the_wait_goes_on() -> None:
    root = py_trees.composites.Sequence("procedure", memory=True, children=[
        _WaitsForAClick(60), Step("infuse", 20, py_trees.common.Status.SUCCESS)])
    executive = Executive(root, EstopAt(engaged=10, reset=30), RobotLink(Commands(), N_JOINTS),  # type: ignore[arg-type]
                          lambda _f, _s: None, SnapshotStream(root, lambda _s: None, "t", "t"), dict,
                          frame_rate_hz=30.0)
    assert executive.run(max_duration_s=60.0).status == "success"  # nothing moved while it waited
