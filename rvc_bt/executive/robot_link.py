"""The robot as the skills see it: the latest state, and one joint-velocity command per control tick.

Commands carry the seq of the state they answer (lockstep: the device advances when the command for its
current step arrives), a stamp and a deadline after which the device stops by itself. Whatever the tree
does in a tick, exactly one command goes out when the tick ends (`flush`): the last one set in the tick
(so a halted skill's stop wins over its own earlier command), or zero velocity when nothing moved.
"""

from __future__ import annotations

import math
import os
import socket
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from rvc_bt.log import get_logger
from rvc_bt.transport.bus import TypedPublisher
from rvc_bt.transport.codec import RobotCommand, RobotState

Array = NDArray[np.float64]
_log = get_logger("robot")


@dataclass
class CommandLog:
    """The commands sent so far (for summaries, recordings and tests)."""

    sent: int = 0
    resent: int = 0  # lockstep: the last command repeated because the device's state did not advance
    stops: int = 0
    last_reason: str = ""
    history: list[tuple[int, tuple[float, ...]]] = field(default_factory=list)
    keep_history: bool = False


def executive_sender() -> str:
    """This process's sender name on robot commands: "executive@HOST:PID". The device gives the robot to
    the first sender and refuses the others, so two executives on one robot must not share a name."""
    return f"executive@{socket.gethostname()}:{os.getpid()}"


class RobotLink:
    """Latest robot state in, one command per tick out; `stop()` is always safe to call."""

    def __init__(self, publisher: TypedPublisher, n_joints: int, deadline_periods: float = 3.0,
                 control_period_s: float = 1.0 / 60.0, sender: str = "executive", lockstep: bool = True) -> None:
        self._publisher = publisher
        self.n_joints = n_joints
        self.deadline_periods = deadline_periods
        self.control_period_s = control_period_s
        self.sender = sender
        self.lockstep = lockstep
        self.state: RobotState | None = None
        self._pending: Array | None = None
        self._pending_reason = ""
        self._state_wall_s: float | None = None
        self.sent_perf_s: float | None = None  # time.perf_counter() right after the last command went out
        self.log = CommandLog()
        self.last_dq = np.zeros(n_joints)
        self.last_command: RobotCommand | None = None
        self._stop_reason_logged: str | None = None  # the reason of the stop last logged, while stopped

    @property
    def q(self) -> Array:
        if self.state is None:
            raise RuntimeError("robot link: no robot state yet")
        return np.asarray(self.state.q, dtype=float)

    @property
    def dq(self) -> Array:
        return self.last_dq.copy()

    def begin_tick(self, state: RobotState) -> None:
        """Take the state this tick answers; nothing is commanded yet."""
        self.state = state
        self._state_wall_s = time.monotonic()
        self._pending = None
        self._pending_reason = ""

    @property
    def commanded_this_tick(self) -> bool:
        return self._pending is not None

    def command(self, dq: Array, reason: str = "") -> None:
        """Set this tick's joint velocities (the last call in a tick wins; sent by `flush`)."""
        values = np.asarray(dq, dtype=float)
        if values.shape != (self.n_joints,) or not np.all(np.isfinite(values)):
            _log.error("command_refused", reason="non-finite or wrong length", dq=repr(values))
            values = np.zeros(self.n_joints)
        self._pending = values
        self._pending_reason = reason
        self._stop_reason_logged = None  # a motion: the next stop is logged again

    def stop(self, reason: str = "") -> None:
        """Command zero velocity for this tick (halted skill, guard failure, shutdown).

        Logged when the robot starts stopping or the reason changes, not on every tick of a hold (a log
        call costs tens of µs on the frame → command path, and 60 identical lines a second say nothing).
        """
        self.log.stops += 1
        if reason != self._stop_reason_logged:
            _log.info("robot_stop", reason=reason)
        self.command(np.zeros(self.n_joints), reason=reason or "stop")
        self._stop_reason_logged = reason

    def flush(self) -> RobotCommand | None:
        """Publish this tick's one command (zero when nothing was set); returns it."""
        if self.state is None:
            return None
        values = self._pending if self._pending is not None else np.zeros(self.n_joints)
        stamp = self.state.stamp_s
        cmd = RobotCommand(seq=self.state.seq, stamp_s=stamp,
                           deadline_s=stamp + self.deadline_periods * self.control_period_s,
                           dq=tuple(float(v) for v in values), sender=self.sender)
        self._publisher.put(cmd)
        self.sent_perf_s = time.perf_counter()
        self.last_command = cmd
        self.last_dq = values
        self.log.sent += 1
        self.log.last_reason = self._pending_reason or "hold"
        if self.log.keep_history:
            self.log.history.append((cmd.seq, cmd.dq))
        self._pending = None
        return cmd

    def resend(self) -> RobotCommand | None:
        """Publish the last command again, unchanged (same seq: a device that already took it ignores it).

        Lockstep recovery: a command lost on the way leaves the device republishing the state it answers.
        """
        if self.last_command is None:
            return None
        self._publisher.put(self.last_command)
        self.log.resent += 1
        _log.warning("command_resent", seq=self.last_command.seq, resent=self.log.resent,
                     why="the device's state did not advance: the command was presumed lost")
        return self.last_command

    def is_moving(self, threshold: float = 1e-12) -> bool:
        return bool(np.any(np.abs(self.last_dq) > threshold))

    def state_age_wall_s(self) -> float:
        """Seconds since the current state arrived (inf without one); 0 in lockstep, where the device waits."""
        if self._state_wall_s is None:
            return math.inf
        return 0.0 if self.lockstep else time.monotonic() - self._state_wall_s
