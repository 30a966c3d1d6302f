"""The MPC's preparation/feedback split: `prepare(q, dq)` builds the state-dependent half of the next QP,
and a `solve` at that state gives bit for bit the command it gives without it. Real ProxSuite and
Pinocchio; `PrepareMpc` (the executive's hook) is driven with a small fake of our RobotLink."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from rvc_bt.bench.mpc_bench import _procedure
from rvc_bt.control.mpc import MotionRequest, MpcSettings, MpcStatus, RcmMpc
from rvc_bt.executive.mpc_prepare import PrepareMpc
from rvc_bt.model.robot_model import RobotModel
from rvc_bt.transport.codec import RobotState


def _drive(robot: RobotModel, mpc: RcmMpc, prepare: bool, speed_guess: float | None = None) -> np.ndarray:
    """Two randomized procedures (descend, navigate on a plane, lower, insert, retract on lines, each at
    its own speed) closed on the robot model; every commanded dq and whether it was solved."""
    rng = np.random.default_rng(11)
    q, dq = robot.neutral(), np.zeros(robot.nq)
    out = []
    for _ in range(2):
        for _name, make_request, steps in _procedure(rng):
            request = make_request(robot.kinematics(q))
            for _step in range(steps):
                if prepare:
                    mpc.prepare(q, dq, speed_guess)
                result = mpc.solve(q, request, dq)
                out.append(np.r_[result.dq, float(result.ok)])
                dq = result.dq
                q = q + dq * mpc.settings.dt_s
    return np.array(out)


@pytest.mark.parametrize("latency_steps", [0, 1])
def test_a_prepared_solve_commands_exactly_what_an_unprepared_one_does(robot: RobotModel,
                                                                       latency_steps: int) -> None:
    settings = MpcSettings(latency_steps=latency_steps)
    plain, prepared = RcmMpc(robot, settings), RcmMpc(robot, settings)
    expected = _drive(robot, plain, prepare=False)
    got = _drive(robot, prepared, prepare=True)
    assert expected[:, -1].all()  # every tick solved
    assert np.array_equal(got, expected)  # bit for bit, every tick
    assert plain.prepared_hits == 0
    # Only a phase's first solve can miss (its speed limit is not the one prepared for): 10 phases.
    assert prepared.solves - 10 <= prepared.prepared_hits < prepared.solves


def test_a_wrong_speed_guess_is_rebuilt_not_reused(robot: RobotModel) -> None:
    expected = _drive(robot, RcmMpc(robot), prepare=False)
    mpc = RcmMpc(robot)
    got = _drive(robot, mpc, prepare=True, speed_guess=7e-3)  # no phase asks for 7 mm/s
    assert np.array_equal(got, expected)
    assert mpc.prepared_hits == 0


def test_prepare_ignores_bad_input_and_solve_still_reports_it(robot: RobotModel) -> None:
    mpc = RcmMpc(robot)
    q = robot.neutral()
    mpc.prepare(np.full(robot.nq, np.nan))
    mpc.prepare(q[:3])
    mpc.prepare(q, np.full(robot.nq, np.inf))
    mpc.prepare(q, None, -1.0)
    result = mpc.solve(np.full(robot.nq, np.nan), MotionRequest(np.zeros(3)))
    assert result.status is MpcStatus.INVALID_INPUT and not np.any(result.dq)
    tip = robot.kinematics(q).tip_m
    assert mpc.solve(q, MotionRequest(tip + np.array([1e-4, 0.0, 0.0]))).ok
    assert mpc.prepared_hits == 0


def test_a_path_request_does_not_alter_the_prepared_hessian(robot: RobotModel) -> None:
    """A request with a path adds its terms to a copy: a later request at the same state sees none."""
    from rvc_bt.control.path_constraint import PathConstraint

    q, dq = robot.neutral(), np.zeros(robot.nq)
    tip = robot.kinematics(q).tip_m
    mpc = RcmMpc(robot)
    mpc.prepare(q, dq)
    assert mpc._lin is not None
    before = mpc._lin.hessian.copy()
    lined = MotionRequest(tip + np.array([2e-4, 0.0, 0.0]), PathConstraint.line(tip, np.array([1.0, 0.0, 0.0])))
    assert mpc.solve(q, lined, dq).ok
    assert mpc.prepared_hits == 1
    assert np.array_equal(mpc._lin.hessian, before)
    assert not mpc._lin.hessian.flags.writeable


@dataclass
class FakeRobot:
    q: np.ndarray
    dq: np.ndarray = field(default_factory=lambda: np.zeros(5))


def test_the_hook_prepares_only_while_the_tree_drives_the_mpc(robot: RobotModel) -> None:
    mpc = RcmMpc(robot)
    fake = FakeRobot(robot.neutral())
    hook = PrepareMpc(mpc, fake)  # type: ignore[arg-type]
    state = RobotState(seq=0, stamp_s=0.0, q=tuple(fake.q), dq=(0.0,) * 5, mode="ok")
    hook(state)
    assert hook.prepared == 0  # nothing solved yet: nothing to prepare for
    tip = robot.kinematics(fake.q).tip_m
    mpc.solve(fake.q, MotionRequest(tip + np.array([1e-4, 0.0, 0.0])), fake.dq)
    hook(state)
    assert hook.prepared == 1
    assert mpc.solve(fake.q, MotionRequest(tip + np.array([1e-4, 0.0, 0.0])), fake.dq).ok
    assert mpc.prepared_hits == 1
    hook(state)
    hook(state)  # a tick without a solve in between (holding): no more preparing
    assert hook.prepared == 2
