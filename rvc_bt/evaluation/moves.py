"""MPC-driven tip moves on a `SimHarness`: go to a point (free, on a plane, or along a line) step by step.

Each step solves the MPC at the measured q, sends its first velocity and hands the step to a callback,
which may stop the move early (returning True) — how a detector stops a lowering.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from rvc_bt.control.mpc import MotionRequest
from rvc_bt.control.path_constraint import PathConstraint
from rvc_bt.evaluation.harness import SimHarness, Step

Array = NDArray[np.float64]
OnStep = Callable[[Step], bool]


def move_tip(h: SimHarness, target_m: Array, *, speed_m_s: float, path: PathConstraint | None = None,
             tolerance_m: float = 1e-6, max_steps: int = 900, on_step: OnStep | None = None) -> tuple[Step, bool]:
    """Drive the kinematic tip to `target_m`; returns (last step, stopped by the callback). Blocks."""
    target = np.asarray(target_m, dtype=np.float64)
    request = MotionRequest(target_m=target, path=path or PathConstraint.free(), tip_speed_limit_m_s=speed_m_s)
    for _ in range(max_steps):
        q, dq = h.last.q, h.last.dq
        tip = h.robot.kinematics(q).tip_m
        if float(np.linalg.norm(tip - target)) < tolerance_m and float(np.linalg.norm(dq)) < 1e-5:
            return h.last, False
        step = h.step(h.mpc.solve(q, request, h.last_command).dq)
        if on_step is not None and on_step(step):
            return step, True
    return h.last, False


def hold(h: SimHarness, steps: int, on_step: OnStep | None = None) -> Step:
    """Command zero velocity for `steps` steps (the robot brakes within its acceleration limit)."""
    for _ in range(steps):
        step = h.step(np.zeros(h.robot.nq))
        if on_step is not None:
            on_step(step)
    return h.last
