"""The simulated robot device: integrates commanded joint velocities under the device's own safety rules.

What a real robot controller does below the wire: one control step of command latency, position /
velocity / acceleration limits enforced by clipping (and counted), malformed or out-of-order commands
rejected (and counted), a safe stop when the active command's deadline passes, a latched e-stop, and
command ownership: the first sender of a session owns the robot; commands from any other sender are
rejected, counted and logged until the owner has been silent past `owner_timeout_s` — of device time
or of wall-clock (monotonic) time, whichever lapses first — or is released (`release_ownership()`, or
the explicit e-stop reset). The wall-clock rule matters in lockstep, where the device clock only
advances on the owner's commands: an owner that stops stepping would otherwise hold the robot forever.
Kinematics come from the same URDF the device serves, through the executive's Pinocchio `RobotModel`.
Not the place for tissue contact (sim/tissue.py) or for Zenoh (sim/server.py).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from rvc_bt.log import get_logger
from rvc_bt.model.description import RobotDescription, ToolFrames
from rvc_bt.model.robot_model import RobotModel
from sim.robot_description import (
    ELBOW_FRAME,
    SHAFT_FRAME,
    TIP_FRAME,
    NeedleRobotSpec,
    acceleration_limits,
    build_urdf,
)
from sim.shallow_copy import shallow_copy

Array = NDArray[np.float64]
RobotMode = Literal["ok", "stopped", "estopped"]
CONTROL_PERIOD_S = 1.0 / 60.0
OWNER_TIMEOUT_S = 0.5  # device or wall time an owner may stay silent before another sender may take over
_FOREIGN_LOG_EVERY = 60  # log the first foreign command of a sender, then every 60th
_log = get_logger("sim.robot")


class JointCommand(Protocol):
    """What the robot reads from a command (codec.RobotCommand has these fields)."""

    @property
    def seq(self) -> int: ...

    @property
    def deadline_s(self) -> float: ...

    @property
    def dq(self) -> Sequence[float]: ...


def _sender_of(command: object) -> str:
    """The command's sender name (codec.RobotCommand.sender); "" when the command carries none."""
    sender = getattr(command, "sender", "")
    return sender if isinstance(sender, str) else repr(sender)


@dataclass
class LimitCounters:
    """How often the device clipped a command or a state to its limits (one count per joint per step)."""

    position: int = 0
    velocity: int = 0
    acceleration: int = 0


@dataclass(frozen=True)
class _Accepted:
    seq: int
    deadline_s: float
    dq: Array


@dataclass(frozen=True)
class NeedlePoints:
    """Nominal (kinematic) holder, elbow and tip positions, world frame, metres."""

    holder_m: Array
    elbow_m: Array
    tip_m: Array
    rcm_error_m: float


def sim_description(spec: NeedleRobotSpec | None = None) -> RobotDescription:
    """The RobotDescription this device serves: URDF, trocar point, tool frames, acceleration limits."""
    spec = spec or NeedleRobotSpec()
    return RobotDescription(
        urdf=build_urdf(spec),
        trocar_m=tuple(float(v) for v in spec.eye.trocar_m),  # type: ignore[arg-type]
        frames=ToolFrames(tip=TIP_FRAME, elbow=ELBOW_FRAME, shaft=SHAFT_FRAME),
        accel_limits=tuple(acceleration_limits(spec)),
    )


class SimRobot:
    """Joint-velocity-controlled robot integrated at the control period; not thread-safe (one owner)."""

    def __init__(self, spec: NeedleRobotSpec | None = None, dt_s: float = CONTROL_PERIOD_S,
                 owner_timeout_s: float = OWNER_TIMEOUT_S,
                 monotonic_s: Callable[[], float] = time.monotonic) -> None:
        """`monotonic_s` is the wall clock of the ownership timeout (a test passes a fake one)."""
        self._monotonic_s = monotonic_s
        self.spec = spec or NeedleRobotSpec()
        self.description = sim_description(self.spec)
        self.model = RobotModel(self.description)
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"SimRobot: dt_s must be a finite positive number of seconds, got {dt_s!r}")
        self.dt_s = float(dt_s)
        if not (math.isfinite(owner_timeout_s) and owner_timeout_s > 0):
            raise ValueError(f"SimRobot: owner_timeout_s must be a finite positive number of seconds, "
                             f"got {owner_timeout_s!r}")
        self.owner_timeout_s = float(owner_timeout_s)
        self.nq = self.model.nq
        model = self.model
        # per joint, as floats: velocity limit, largest velocity change in one period, position limits
        self._limits_per_joint = (model.v_limit.tolist(), (model.a_limit * self.dt_s).tolist(),
                                  model.q_lower.tolist(), model.q_upper.tolist())
        self.limits = LimitCounters()
        self.reset()

    def reset(self) -> None:
        """Back to home (q = 0), at rest, e-stop released, counters zeroed."""
        self.q: Array = self.model.neutral()
        self._needle_cache: tuple[bytes, NeedlePoints] | None = None
        self.dq: Array = np.zeros(self.nq)
        self.estopped = False
        self.rejected_commands = 0
        self.foreign_commands = 0  # the part of rejected_commands that came from a non-owner
        self.last_command_seq = -1
        self.limits = LimitCounters()
        self.owner: str | None = None
        self._owner_seen_s = -math.inf  # device time (of the last step) when the owner was last accepted
        self._owner_seen_wall_s = -math.inf  # monotonic wall time of the same
        self._now_s = 0.0  # start time of the last step: the device clock that submit() reads
        self._foreign_by_sender: dict[str, int] = {}
        self._pending: _Accepted | None = None
        self._active: _Accepted | None = None
        self._active_valid = False

    @property
    def mode(self) -> RobotMode:
        """"estopped" while latched, "ok" while a valid command is active, else "stopped"."""
        if self.estopped:
            return "estopped"
        return "ok" if self._active_valid else "stopped"

    def submit(self, command: JointCommand) -> bool:
        """Queue a command for the next step; returns False (and counts it) when it is rejected.

        Rejected: wrong length, a non-finite velocity or deadline, a seq not above the last accepted one
        (of the same owner), any command while the e-stop is latched, and any command from a sender other
        than the owner while the owner is active (also counted in `foreign_commands`, and logged).
        The first valid command's sender becomes the owner; a new owner starts its own seq order.
        """
        try:
            dq = np.asarray(command.dq, dtype=float).reshape(-1)
            seq = int(command.seq)
            deadline = float(command.deadline_s)
        except (TypeError, ValueError):
            self.rejected_commands += 1
            return False
        if (self.estopped or dq.shape != (self.nq,) or not np.all(np.isfinite(dq))
                or not math.isfinite(deadline)):
            self.rejected_commands += 1
            return False
        sender = _sender_of(command)
        takeover = sender != self.owner
        if takeover and self.owner_active():
            self._reject_foreign(sender, seq)
            return False
        if not takeover and seq <= self.last_command_seq:
            self.rejected_commands += 1
            return False
        if takeover:
            self._take_ownership(sender)
        self._owner_seen_s = self._now_s
        self._owner_seen_wall_s = self._monotonic_s()
        self.last_command_seq = seq
        self._pending = _Accepted(seq=seq, deadline_s=deadline, dq=dq)
        return True

    def _take_ownership(self, sender: str) -> None:
        """Make `sender` the owner (logged: a first owner, or a takeover with how long the old one was silent)."""
        if self.owner is not None:
            _log.warning("robot ownership taken over", previous_owner=self.owner, owner=sender,
                         silent_s=round(self._now_s - self._owner_seen_s, 3),
                         silent_wall_s=round(self._monotonic_s() - self._owner_seen_wall_s, 3))
        else:
            _log.info("robot owned", owner=sender)
        self.owner = sender

    def submit_late(self, command: JointCommand, submitted_s: float) -> bool:
        """Submit `command` as if it had arrived just before the last `step`, when the device clock read
        `submitted_s`: checked and counted exactly as `submit` then, and when accepted it is the command
        that `step` would have promoted, so the next step integrates it. Returns whether it was accepted.

        For a device that runs a step before its command arrives (the lockstep simulator's pipelining):
        that step integrates the command before this one and only promotes the queued one, so it is
        fully determined without it. Only valid right after a `step` with nothing queued (the command
        that step kept active, if any, is what a rejected `command` leaves in place, as in `step`).
        """
        if self._pending is not None:
            raise RuntimeError("SimRobot.submit_late: a command is already queued for the next step")
        stepped_s = self._now_s
        self._now_s = float(submitted_s)  # ownership and its timeout read the clock as submit did then
        try:
            accepted = self.submit(command)
        finally:
            self._now_s = stepped_s
        if accepted:  # accepted implies not e-stopped: step would have kept it as the active command
            self._active, self._pending = self._pending, None
        return accepted

    @property
    def clock_s(self) -> float:
        """The device clock `submit` reads: the start time of the last step (0 before the first)."""
        return self._now_s

    def is_foreign(self, command: object) -> bool:
        """True when `command` comes from a sender other than the active owner (it would be rejected).

        A lockstep device must not advance on such a command: it would let a foreign sender pace the
        robot, displace the owner's commands (stale seq) and so make the owner look silent.
        """
        return _sender_of(command) != self.owner and self.owner_active()

    def owner_active(self) -> bool:
        """True while an owner exists and its last accepted command is within `owner_timeout_s` both of
        device time and of wall-clock (monotonic) time; past either, another sender may take over."""
        if self.owner is None:
            return False
        device_silent_s = self._now_s - self._owner_seen_s
        wall_silent_s = self._monotonic_s() - self._owner_seen_wall_s
        return device_silent_s <= self.owner_timeout_s and wall_silent_s <= self.owner_timeout_s

    def release_ownership(self) -> None:
        """Explicitly release the robot: the next valid command's sender becomes the owner."""
        if self.owner is not None:
            _log.info("robot ownership released", owner=self.owner)
        self.owner = None
        self._owner_seen_s = -math.inf
        self._owner_seen_wall_s = -math.inf

    def _reject_foreign(self, sender: str, seq: int) -> None:
        self.rejected_commands += 1
        self.foreign_commands += 1
        n = self._foreign_by_sender.get(sender, 0) + 1
        self._foreign_by_sender[sender] = n
        if n == 1 or n % _FOREIGN_LOG_EVERY == 0:
            _log.warning("command from a non-owner rejected", sender=sender, owner=self.owner, seq=seq,
                         rejected_from_sender=n)

    def set_estop(self, engaged: bool) -> None:
        """Latch (engaged) or explicitly release the e-stop; latching drops every queued command.

        The release (the operator's explicit reset) also releases command ownership; the robot is then
        `stopped` until a new valid command acts (docs/drivers.md, robot contract item 4).
        """
        if engaged:
            self.estopped = True
            self._pending = None
            self._active = None
            self._active_valid = False  # no command drives the robot: `stopped`, not `ok`, after the reset
            self.dq = np.zeros(self.nq)
        else:
            if self.estopped:
                self.release_ownership()
            self.estopped = False

    def step(self, now_s: float) -> None:
        """Advance one control period starting at simulated or wall time `now_s`.

        The command received before the previous step drives this one (one step of latency), and keeps
        driving the steps after it until a newer command replaces it or its deadline passes. A command
        whose deadline is at or before `now_s`, no command, or the e-stop brake the robot to zero within
        this step (a hardware brake, not limited by the acceleration limit); an expired command is dropped.
        """
        self._now_s = float(now_s)
        active = self._active
        if self._pending is not None:  # the newest command drives from the next step on
            self._active, self._pending = self._pending, None
        if self.estopped:
            self._active = None
            self._active_valid = False
            self.dq = np.zeros(self.nq)
            return
        self._active_valid = active is not None and active.deadline_s > now_s
        if not self._active_valid or active is None:
            self._active_valid = False
            if self._active is active:  # expired with nothing newer queued: stop until a new command
                self._active = None
            self.dq = np.zeros(self.nq)
            return
        self._integrate(active.dq)

    def _integrate(self, dq_cmd: Array) -> None:
        """One period of `dq_cmd` under the velocity, acceleration and position limits, each clip counted.

        Joint by joint in Python floats: on 5 joints the NumPy form spent its time in per-call overhead.
        The operations are the same IEEE ones in the same order, so q and dq come out bit-identical.
        min/max and np.minimum/np.maximum differ only on a tie of +0 with −0 (Python keeps the first
        argument, NumPy the second). None arises here: the velocity bounds and the velocity changes allowed
        in a period are nonzero, and a position is −0 only if it started so or a limit is −0."""
        dt = self.dt_s
        v_lims, max_changes, lowers, uppers = self._limits_per_joint
        q_out, dq_out = [], []
        clipped_v = clipped_a = clipped_q = 0
        for cmd, dq0, q0, v_lim, max_change, lower, upper in zip(
                dq_cmd.tolist(), self.dq.tolist(), self.q.tolist(), v_lims, max_changes, lowers, uppers,
                strict=True):
            dq = min(max(cmd, -v_lim), v_lim)
            clipped_v += dq != cmd
            wanted = dq - dq0
            change = min(max(wanted, -max_change), max_change)
            clipped_a += abs(wanted) > max_change * (1 + 1e-12)
            dq = dq0 + change
            q = q0 + dq * dt
            q_clipped = min(max(q, lower), upper)
            if q_clipped != q:
                clipped_q += 1
                dq = 0.0
            q_out.append(q_clipped)
            dq_out.append(dq)
        self.limits.velocity += clipped_v
        self.limits.acceleration += clipped_a
        self.limits.position += clipped_q
        self.q, self.dq = np.array(q_out), np.array(dq_out)

    def clone(self) -> SimRobot:
        """A copy that steps on its own (SimRig.clone): what a step edits in place (the limit counters,
        the per-sender rejections) is copied; the rest is shared, as a step replaces it (q, dq, the needle
        cache, accepted commands) or never changes it (spec, description, model)."""
        twin = shallow_copy(self)
        twin.limits = shallow_copy(self.limits)
        twin._foreign_by_sender = dict(self._foreign_by_sender)
        return twin

    def needle(self) -> NeedlePoints:
        """Nominal needle points at the current q (holder = shaft frame origin); computed once per q."""
        key = self.q.tobytes()
        cached = self._needle_cache
        if cached is not None and cached[0] == key:
            return cached[1]
        pose = self.model.needle_pose(self.q)
        points = NeedlePoints(
            holder_m=pose.shaft_origin_m,
            elbow_m=pose.elbow_m,
            tip_m=pose.tip_m,
            rcm_error_m=float(np.linalg.norm(self.model.rcm_error(pose))),
        )
        self._needle_cache = (key, points)
        return points
