"""The simulated robot device: integrates commanded joint velocities under the device's own safety rules.

What a real robot controller does below the wire: one control step of command latency, position /
velocity / acceleration limits enforced by clipping (and counted), malformed or out-of-order commands
rejected (and counted), a safe stop when the active command's deadline passes, and a latched e-stop.
Kinematics come from the same URDF the device serves, through the executive's Pinocchio `RobotModel`.
Not the place for tissue contact (sim/tissue.py) or for Zenoh (sim/server.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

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

Array = NDArray[np.float64]
RobotMode = Literal["ok", "stopped", "estopped"]
CONTROL_PERIOD_S = 1.0 / 60.0


class JointCommand(Protocol):
    """What the robot reads from a command (codec.RobotCommand has these fields)."""

    @property
    def seq(self) -> int: ...

    @property
    def deadline_s(self) -> float: ...

    @property
    def dq(self) -> Sequence[float]: ...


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

    def __init__(self, spec: NeedleRobotSpec | None = None, dt_s: float = CONTROL_PERIOD_S) -> None:
        self.spec = spec or NeedleRobotSpec()
        self.description = sim_description(self.spec)
        self.model = RobotModel(self.description)
        self.dt_s = float(dt_s)
        self.nq = self.model.nq
        self.limits = LimitCounters()
        self.reset()

    def reset(self) -> None:
        """Back to home (q = 0), at rest, e-stop released, counters zeroed."""
        self.q: Array = self.model.neutral()
        self.dq: Array = np.zeros(self.nq)
        self.estopped = False
        self.rejected_commands = 0
        self.last_command_seq = -1
        self.limits = LimitCounters()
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

        Rejected: wrong length, a non-finite velocity or deadline, a seq not above the last accepted one,
        or any command while the e-stop is latched.
        """
        try:
            dq = np.asarray(command.dq, dtype=float).reshape(-1)
            seq = int(command.seq)
            deadline = float(command.deadline_s)
        except (TypeError, ValueError):
            self.rejected_commands += 1
            return False
        if (self.estopped or dq.shape != (self.nq,) or not np.all(np.isfinite(dq))
                or not math.isfinite(deadline) or seq <= self.last_command_seq):
            self.rejected_commands += 1
            return False
        self.last_command_seq = seq
        self._pending = _Accepted(seq=seq, deadline_s=deadline, dq=dq)
        return True

    def set_estop(self, engaged: bool) -> None:
        """Latch (engaged) or explicitly release the e-stop; latching drops every queued command."""
        if engaged:
            self.estopped = True
            self._pending = None
            self._active = None
            self.dq = np.zeros(self.nq)
        else:
            self.estopped = False

    def step(self, now_s: float) -> None:
        """Advance one control period starting at simulated or wall time `now_s`.

        The command received before the previous step drives this one (one step of latency). A command
        whose deadline is at or before `now_s`, no command, or the e-stop brake the robot to zero within
        this step (a hardware brake, not limited by the acceleration limit).
        """
        active = self._active
        self._active = self._pending
        self._pending = None
        if self.estopped:
            self._active = None
            self._active_valid = False
            self.dq = np.zeros(self.nq)
            return
        self._active_valid = active is not None and active.deadline_s > now_s
        if not self._active_valid or active is None:
            self._active_valid = False
            self.dq = np.zeros(self.nq)
            # keep the newest command: it may still be valid for the next step
            return
        self._integrate(active.dq)

    def _integrate(self, dq_cmd: Array) -> None:
        model, dt = self.model, self.dt_s
        v_lim = model.v_limit
        dq = np.clip(dq_cmd, -v_lim, v_lim)
        self.limits.velocity += int(np.count_nonzero(dq != dq_cmd))
        max_change = model.a_limit * dt
        change = np.clip(dq - self.dq, -max_change, max_change)
        self.limits.acceleration += int(np.count_nonzero(np.abs(dq - self.dq) > max_change * (1 + 1e-12)))
        dq = self.dq + change
        q = self.q + dq * dt
        q_clipped = np.clip(q, model.q_lower, model.q_upper)
        at_limit = q_clipped != q
        self.limits.position += int(np.count_nonzero(at_limit))
        dq = np.where(at_limit, 0.0, dq)
        self.q, self.dq = q_clipped, dq

    def needle(self) -> NeedlePoints:
        """Nominal needle points at the current q (holder = shaft frame origin)."""
        kin = self.model.kinematics(self.q)
        return NeedlePoints(
            holder_m=kin.shaft_origin_m,
            elbow_m=kin.elbow_m,
            tip_m=kin.tip_m,
            rcm_error_m=float(np.linalg.norm(self.model.rcm_error(kin))),
        )
