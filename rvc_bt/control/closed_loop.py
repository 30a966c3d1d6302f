"""A kinematic closed loop around the MPC (integrate q += dq·dt), for tests, benchmarks and planning checks.

This is not the simulator (no tissue, no latency, no Zenoh): it answers "what does the controller do on
a perfect robot", which is what the MPC's own contract is about.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from rvc_bt.control.mpc import MotionRequest, MpcResult, RcmMpc

Array = NDArray[np.float64]


@dataclass
class LoopTrace:
    """Per-step record of a closed-loop run (SI units)."""

    q: list[Array] = field(default_factory=list)
    dq: list[Array] = field(default_factory=list)
    tip_m: list[Array] = field(default_factory=list)
    rcm_error_m: list[float] = field(default_factory=list)
    results: list[MpcResult] = field(default_factory=list)

    @property
    def rcm_error_max_m(self) -> float:
        return max(self.rcm_error_m) if self.rcm_error_m else 0.0


def run_closed_loop(mpc: RcmMpc, q0: Array, request: Callable[[int, Array], MotionRequest] | MotionRequest,
                    steps: int) -> LoopTrace:
    """Run `steps` ticks from q0; `request` is fixed or a function of (step, tip) (blocks; pure CPU)."""
    robot = mpc.robot
    q = np.array(q0, dtype=float)
    dq = np.zeros(robot.nq)
    trace = LoopTrace()
    for step in range(steps):
        kin = robot.kinematics(q)
        req = request(step, kin.tip_m) if callable(request) else request
        result = mpc.solve(q, req, dq)
        dq = result.dq
        q = q + dq * mpc.settings.dt_s
        after = robot.kinematics(q)
        trace.q.append(q.copy())
        trace.dq.append(dq.copy())
        trace.tip_m.append(after.tip_m)
        trace.rcm_error_m.append(float(np.linalg.norm(robot.rcm_error(after))))
        trace.results.append(result)
    return trace
