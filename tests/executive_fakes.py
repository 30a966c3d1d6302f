"""Small fakes of the executive's device side for tests of the real Executive: a command sink, a device
link that serves 60 Hz states (and can be lost), and a behaviour that runs for a number of ticks."""

from __future__ import annotations

from typing import Any

import py_trees

from rvc_bt.errors import DeviceError
from rvc_bt.transport.codec import Frame, RobotCommand, RobotState

N_JOINTS = 5
Status = py_trees.common.Status


class Commands:
    def __init__(self) -> None:
        self.sent: list[RobotCommand] = []

    def put(self, message: Any, **_kw: Any) -> None:
        self.sent.append(message)


class Link:
    """States seq 0, 1, 2, … at 60 Hz, no frames; after `lost_after` states the device is gone."""

    def __init__(self, lost_after: int | None = None) -> None:
        self.lost_after = lost_after
        self.frames = self

    def latest(self) -> Frame | None:
        return None

    def wait_state(self, after_seq: int, _timeout_s: float, resend: object = None) -> RobotState:
        seq = after_seq + 1
        if self.lost_after is not None and seq >= self.lost_after:
            raise DeviceError("no robot_state within 5 s")
        return RobotState(seq=seq, stamp_s=seq / 60.0, q=(0.0,) * N_JOINTS, dq=(0.0,) * N_JOINTS, mode="ok")

    def wait_frame(self, min_stamp_s: float, _timeout_s: float) -> Frame | None:
        return None


class Step(py_trees.behaviour.Behaviour):
    """RUNNING for `ticks` ticks, then `end` (or RUNNING for ever when `end` is None)."""

    def __init__(self, name: str, ticks: int, end: Status | None) -> None:
        super().__init__(name)
        self.left, self.end = ticks, end

    def update(self) -> Status:
        self.left -= 1
        if self.left > 0 or self.end is None:
            self.feedback_message = f"{max(self.left, 0)} ticks left"
            return Status.RUNNING
        self.feedback_message = "done" if self.end == Status.SUCCESS else "no contact"
        return self.end
