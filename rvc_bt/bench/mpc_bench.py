"""`rvc-bt bench mpc`: time the MPC over a realistic closed-loop procedure on the simulated robot's model.

The motion script has the procedure's shape: descend to a safe height, navigate on that plane to a
random goal, lower along Z (line), insert along the tip axis (line), retract along it. The robot is a
perfect kinematic loop (q += dq·dt), so the numbers are the controller's own.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from rvc_bt.control.mpc import MotionRequest, MpcSettings, RcmMpc
from rvc_bt.control.path_constraint import PathConstraint
from rvc_bt.errors import UsageError
from rvc_bt.model.description import RobotDescription
from rvc_bt.model.robot_model import Kinematics, RobotModel
from rvc_bt.stats import summarize
from sim.robot_description import NeedleRobotSpec, acceleration_limits, build_urdf

SAFE_HEIGHT_M = 0.6e-3
Phase = tuple[str, Callable[[Kinematics], MotionRequest], int]


def _procedure(rng: np.random.Generator) -> list[Phase]:
    """One randomized procedure: each phase builds its request from the kinematics at its start."""
    goal = np.array([rng.uniform(-1.5e-3, 1.5e-3), rng.uniform(-1.5e-3, 1.5e-3), SAFE_HEIGHT_M])
    up = np.array([0.0, 0.0, 1.0])
    return [
        ("descend", lambda k: MotionRequest(np.array([k.tip_m[0], k.tip_m[1], SAFE_HEIGHT_M])), 120),
        ("navigate", lambda k: MotionRequest(goal, PathConstraint.plane(goal, up)), 240),
        ("lower", lambda k: MotionRequest(k.tip_m - 0.5e-3 * up, PathConstraint.line(k.tip_m, -up),
                                          tip_speed_limit_m_s=0.2e-3), 180),
        ("insert", lambda k: MotionRequest(k.tip_m + 0.15e-3 * k.tip_axis, PathConstraint.line(k.tip_m, k.tip_axis),
                                           tip_speed_limit_m_s=0.1e-3), 150),
        ("retract", lambda k: MotionRequest(k.tip_m - 0.5e-3 * k.tip_axis, PathConstraint.line(k.tip_m, k.tip_axis),
                                            tip_speed_limit_m_s=0.3e-3), 150),
    ]


def bench_mpc(seed: int = 0, procedures: int = 5, horizon: int = 10) -> dict[str, Any]:
    """Run `procedures` randomized procedures; return horizon, solve_us, tick_us and rcm_error_max_um.

    `solve_us` is ProxSuite's own setup+solve time; `tick_us` is the whole controller tick (kinematics,
    QP assembly and solve) as the executive pays it.

    Raises:
        UsageError: `procedures` or `horizon` below 1 (no solve to time, or no QP to build).
    """
    if procedures < 1 or horizon < 1:
        raise UsageError(f"bench mpc: procedures and horizon must be >= 1, got {procedures} and {horizon}")
    spec = NeedleRobotSpec()
    robot = RobotModel(RobotDescription(build_urdf(spec), tuple(spec.eye.trocar_m),
                                        accel_limits=tuple(acceleration_limits(spec))))
    mpc = RcmMpc(robot, MpcSettings(horizon=horizon))
    rng = np.random.default_rng(seed)
    solve_us: list[float] = []
    tick_us: list[float] = []
    iterations: list[int] = []
    rcm_errors: list[float] = []
    statuses: dict[str, int] = {}
    q = robot.neutral()
    dq = np.zeros(robot.nq)
    for _ in range(procedures):
        for _name, make_request, steps in _procedure(rng):
            request = make_request(robot.kinematics(q))
            for _step in range(steps):
                started = time.perf_counter()
                result = mpc.solve(q, request, dq)
                tick_us.append((time.perf_counter() - started) * 1e6)
                solve_us.append(result.qp_time_us)
                iterations.append(result.iterations)
                statuses[result.status.value] = statuses.get(result.status.value, 0) + 1
                dq = result.dq
                q = q + dq * mpc.settings.dt_s
                rcm_errors.append(float(np.linalg.norm(robot.rcm_error(robot.kinematics(q)))))
    return {
        "horizon": horizon,
        "variables": mpc.n_var,
        "inequalities": mpc.n_in,
        "solves": len(tick_us),
        "solve_us": summarize(solve_us),
        "tick_us": summarize(tick_us),
        "iterations": summarize(iterations),
        "statuses": statuses,
        "rcm_error_max_um": max(rcm_errors) * 1e6,
    }
