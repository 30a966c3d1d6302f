"""The RCM-constrained MPC: reaching, the RCM as a hard constraint, limits, path constraints, bad requests."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rvc_bt.control.closed_loop import run_closed_loop
from rvc_bt.control.mpc import MotionRequest, MpcSettings, MpcStatus, RcmMpc
from rvc_bt.control.path_constraint import PathConstraint
from rvc_bt.errors import ControlError
from rvc_bt.model.robot_model import RobotModel

RCM_LIMIT_M = 10e-6


@pytest.fixture
def mpc(robot: RobotModel) -> RcmMpc:
    return RcmMpc(robot)


TARGETS_MM = [(1.5, -1.0, 1.0), (-1.5, 1.5, 0.5), (2.0, 2.0, 2.0), (0.0, -2.0, 0.2), (-2.0, -1.0, 3.0),
              (0.5, 0.5, 0.05)]


@pytest.mark.parametrize("target_mm", TARGETS_MM, ids=[f"{t}" for t in TARGETS_MM])
def test_targets_across_the_workspace_are_reached_with_rcm_held(mpc: RcmMpc, robot: RobotModel,
                                                              target_mm: tuple[float, float, float]) -> None:
    target = np.array(target_mm) * 1e-3
    distance = np.linalg.norm(target - robot.kinematics(robot.neutral()).tip_m)
    steps = int(distance / mpc.settings.tip_speed_limit_m_s / mpc.settings.dt_s * 1.3) + 120
    trace = run_closed_loop(mpc, robot.neutral(), MotionRequest(target), steps)
    assert all(r.ok for r in trace.results)
    assert np.linalg.norm(trace.tip_m[-1] - target) < 2e-6  # settles within 2 µm
    assert trace.rcm_error_max_m <= RCM_LIMIT_M


def test_limits_are_never_exceeded(mpc: RcmMpc, robot: RobotModel) -> None:
    trace = run_closed_loop(mpc, robot.neutral(), MotionRequest(np.array([2.5e-3, -2.5e-3, 0.5e-3])), 500)
    dq = np.array(trace.dq)
    q = np.array(trace.q)
    assert np.all(np.abs(dq) <= robot.v_limit * (1 + 1e-9))
    accel = np.diff(np.vstack([np.zeros(robot.nq), dq]), axis=0) / mpc.settings.dt_s
    assert np.all(np.abs(accel) <= robot.a_limit * (1 + 1e-6))
    assert np.all(q >= robot.q_lower) and np.all(q <= robot.q_upper)
    tip_speed = np.linalg.norm(np.diff(np.array(trace.tip_m), axis=0), axis=1) / mpc.settings.dt_s
    assert tip_speed.max() <= mpc.settings.tip_speed_limit_m_s * 1.01
    assert tip_speed.max() >= 0.8 * mpc.settings.tip_speed_limit_m_s  # and it does use the allowed speed


def test_tip_speed_override_is_obeyed(mpc: RcmMpc, robot: RobotModel) -> None:
    slow = 0.1e-3
    trace = run_closed_loop(mpc, robot.neutral(), MotionRequest(np.array([0.5e-3, 0.0, 1.2e-3]),
                                                                tip_speed_limit_m_s=slow), 200)
    tip_speed = np.linalg.norm(np.diff(np.array(trace.tip_m), axis=0), axis=1) / mpc.settings.dt_s
    assert tip_speed.max() <= slow * 1.01


def test_floor_is_respected(mpc: RcmMpc, robot: RobotModel) -> None:
    floor = 0.8e-3
    trace = run_closed_loop(mpc, robot.neutral(), MotionRequest(np.array([0.5e-3, 0.2e-3, 0.0]), floor_z_m=floor),
                            300)
    z = np.array(trace.tip_m)[:, 2]
    assert z.min() >= floor - 0.5e-6
    assert z[-1] == pytest.approx(floor, abs=2e-6)


def test_line_constrained_lowering_stays_on_its_line(mpc: RcmMpc, robot: RobotModel) -> None:
    start = robot.kinematics(robot.neutral()).tip_m
    line = PathConstraint.line(start, np.array([0.0, 0.0, -1.0]))
    target = start - np.array([0.0, 0.0, 1.0e-3])
    trace = run_closed_loop(mpc, robot.neutral(), MotionRequest(target, line, tip_speed_limit_m_s=0.5e-3), 300)
    deviations = [np.linalg.norm(line.deviation_m(p)) for p in trace.tip_m]
    assert max(deviations) <= 2e-6
    assert np.linalg.norm(trace.tip_m[-1] - target) < 2e-6
    assert trace.rcm_error_max_m <= RCM_LIMIT_M


def test_insertion_along_the_tip_axis_stays_on_its_line(mpc: RcmMpc, robot: RobotModel) -> None:
    kin = robot.kinematics(robot.neutral())
    line = PathConstraint.line(kin.tip_m, kin.tip_axis)
    target = kin.tip_m + 0.3e-3 * kin.tip_axis
    trace = run_closed_loop(mpc, robot.neutral(), MotionRequest(target, line, tip_speed_limit_m_s=0.1e-3), 400)
    assert max(np.linalg.norm(line.deviation_m(p)) for p in trace.tip_m) <= 2e-6
    assert np.linalg.norm(trace.tip_m[-1] - target) < 2e-6


def test_plane_constrained_navigation_keeps_its_height(mpc: RcmMpc, robot: RobotModel) -> None:
    start = robot.kinematics(robot.neutral()).tip_m
    plane = PathConstraint.plane(start, np.array([0.0, 0.0, 1.0]))
    target = start + np.array([1.2e-3, -0.8e-3, 0.5e-3])  # asks to climb too: the plane wins
    trace = run_closed_loop(mpc, robot.neutral(), MotionRequest(target, plane), 300)
    heights = np.array(trace.tip_m)[:, 2]
    assert np.abs(heights - start[2]).max() <= 2e-6
    np.testing.assert_allclose(trace.tip_m[-1][:2], target[:2], atol=2e-6)


def test_trajectory_reference_is_tracked(mpc: RcmMpc, robot: RobotModel) -> None:
    start = robot.kinematics(robot.neutral()).tip_m
    speed, dt = 0.3e-3, mpc.settings.dt_s

    def along(step: int, _tip: np.ndarray) -> MotionRequest:
        times = (step + 1 + np.arange(mpc.settings.horizon)) * dt
        ref = start + np.outer(np.minimum(times, 1.0) * speed, [1.0, 0.0, 0.0])
        return MotionRequest(ref)

    trace = run_closed_loop(mpc, robot.neutral(), along, 120)
    expected = start + np.array([min(120 * dt, 1.0) * speed, 0.0, 0.0])
    assert np.linalg.norm(trace.tip_m[-1] - expected) < 5e-6


def test_rcm_violation_at_start_is_recovered(mpc: RcmMpc, robot: RobotModel) -> None:
    q0 = robot.neutral()
    q0[3] += 5e-3  # roll off the trocar: tens of µm of RCM error
    initial = np.linalg.norm(robot.rcm_error(robot.kinematics(q0)))
    assert initial > 20e-6
    trace = run_closed_loop(mpc, q0, MotionRequest(robot.kinematics(q0).tip_m), 200)
    assert all(r.ok for r in trace.results)
    errors = np.array(trace.rcm_error_m)
    assert errors.max() <= initial  # never worse than where it started
    back = int(np.argmax(errors <= RCM_LIMIT_M))
    assert errors[back] <= RCM_LIMIT_M and back <= 20  # back inside within 20 steps (1/3 s)
    assert errors[back:].max() <= RCM_LIMIT_M  # and stays inside


def test_infeasible_request_gives_zero_velocity_and_status(robot: RobotModel) -> None:
    q = robot.neutral()
    tip = robot.kinematics(q).tip_m
    # Moving fast toward +X while the workspace ends exactly here: the acceleration limit cannot stop it.
    fast = np.linalg.pinv(np.vstack([robot.kinematics(q).tip_jacobian,
                                     robot.rcm_jacobian(robot.kinematics(q))])) @ np.r_[3e-3, 0, 0, 0, 0, 0]
    mpc_tight = RcmMpc(robot, MpcSettings(workspace_max_m=(float(tip[0]), 4e-3, 6e-3), tip_speed_limit_m_s=5e-3))
    result = mpc_tight.solve(q, MotionRequest(tip + np.array([1e-3, 0, 0])), dq_now=fast)
    assert result.status in (MpcStatus.INFEASIBLE, MpcStatus.NOT_CONVERGED)
    assert np.all(result.dq == 0.0)
    assert not result.ok and result.message


@pytest.mark.parametrize(("q", "target", "words"), [
    (np.full(5, np.nan), np.zeros(3), "q must be 5 finite"),
    (np.zeros(4), np.zeros(3), "q must be 5 finite"),
    (np.zeros(5), np.array([np.inf, 0, 0]), "target_m"),
    (np.zeros(5), np.zeros((3, 3)), "target_m"),
], ids=["nan-q", "short-q", "inf-target", "bad-shape"])
def test_invalid_input_gives_zero_velocity(mpc: RcmMpc, q: np.ndarray, target: np.ndarray, words: str) -> None:
    result = mpc.solve(q, MotionRequest(target))
    assert result.status is MpcStatus.INVALID_INPUT
    assert words in result.message
    assert np.all(result.dq == 0.0) and np.all(np.isfinite(result.dq))


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ControlError, match="horizon"):
        MpcSettings(horizon=0)
    with pytest.raises(ControlError, match="tip_speed_limit_m_s"):
        MpcSettings(tip_speed_limit_m_s=-1.0)


def test_horizon_is_at_least_ten(mpc: RcmMpc) -> None:
    assert mpc.settings.horizon >= 10


_coord = st.floats(min_value=-3e-3, max_value=3e-3, allow_nan=False)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(tx=_coord, ty=_coord, tz=st.floats(min_value=0.0, max_value=4e-3),
       q_off=st.lists(st.floats(min_value=-1.0, max_value=1.0), min_size=5, max_size=5),
       v_off=st.lists(st.floats(min_value=-1.0, max_value=1.0), min_size=5, max_size=5))
def test_random_targets_and_starts_never_give_nan(robot: RobotModel, tx: float, ty: float, tz: float,
                                                 q_off: list[float], v_off: list[float]) -> None:
    mpc = RcmMpc(robot)
    q = robot.neutral() + np.array(q_off) * np.array([1e-3, 1e-3, 1e-3, 0.02, 0.02])
    dq = np.array(v_off) * robot.v_limit * 0.2
    for _ in range(5):
        result = mpc.solve(q, MotionRequest(np.array([tx, ty, tz])), dq_now=dq)
        assert np.all(np.isfinite(result.dq))
        assert np.all(np.abs(result.dq) <= robot.v_limit * (1 + 1e-9))
        if not result.ok:
            assert np.all(result.dq == 0.0)
        q, dq = q + result.dq * mpc.settings.dt_s, result.dq


def test_slow_line_started_a_few_um_off_the_tip_is_feasible_and_rejoined(robot: RobotModel) -> None:
    """Regression: insertion at 0.1 mm/s begun while the robot still moves (latency) used to stall the QP."""
    mpc = RcmMpc(robot, MpcSettings(latency_steps=1))
    kin = robot.kinematics(robot.neutral())
    off = kin.tip_m + np.array([0.0, 0.0, -2.5e-6])  # the line starts 2.5 µm below the tip
    line = PathConstraint.line(off, kin.tip_axis)
    request = MotionRequest(off + 300e-6 * kin.tip_axis, line, tip_speed_limit_m_s=0.1e-3)
    trace = run_closed_loop(mpc, robot.neutral(), request, 90)
    assert all(r.ok for r in trace.results)
    assert np.linalg.norm(line.deviation_m(trace.tip_m[-1])) <= 0.5e-6
    assert trace.rcm_error_max_m <= RCM_LIMIT_M
