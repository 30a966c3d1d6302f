"""The robot model: URDF → Pinocchio with tool frames, Jacobians that match finite differences, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from rvc_bt.errors import RobotModelError
from rvc_bt.model.description import RobotDescription, ToolFrames
from rvc_bt.model.eye import EyeGeometry
from rvc_bt.model.robot_model import RobotModel
from sim.robot_description import NeedleRobotSpec, build_urdf


def test_home_pose_matches_the_spec(robot: RobotModel, robot_spec: NeedleRobotSpec) -> None:
    kin = robot.kinematics(robot.neutral())
    holder, elbow, tip = robot_spec.home_points_m()
    np.testing.assert_allclose(kin.tip_m, tip, atol=1e-12)
    np.testing.assert_allclose(kin.elbow_m, elbow, atol=1e-12)
    np.testing.assert_allclose(kin.shaft_origin_m, holder, atol=1e-12)
    assert np.linalg.norm(robot.rcm_error(kin)) < 1e-9
    # the 45° bend: angle between shaft and tip segment
    angle = np.degrees(np.arccos(kin.shaft_axis @ kin.tip_axis))
    assert angle == pytest.approx(45.0, abs=1e-9)
    # tip near the retina at the view centre, tip segment pointing +X and down
    assert EyeGeometry().height_above_retina_m(kin.tip_m) == pytest.approx(1.5e-3, abs=3e-6)
    assert kin.tip_axis[0] > 0.8 and kin.tip_axis[2] < -0.3


def test_limits_are_realistic(robot: RobotModel) -> None:
    assert robot.nq == 5
    assert robot.joint_names == ["stage_x", "stage_y", "stage_z", "roll", "tilt"]
    assert np.all(robot.v_limit[:3] <= 10e-3) and np.all(robot.v_limit[:3] >= 1e-3)
    assert np.all(robot.a_limit > 0)


@pytest.mark.parametrize("seed", range(5))
def test_jacobians_match_finite_differences(robot: RobotModel, seed: int) -> None:
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1, 1, 5) * np.array([2e-3, 2e-3, 2e-3, 0.05, 0.05])
    kin = robot.kinematics(q)
    err = robot.rcm_error(kin)
    step = 1e-7
    for i in range(5):
        dq = np.zeros(5)
        dq[i] = step
        kin2 = robot.kinematics(q + dq)
        np.testing.assert_allclose((kin2.tip_m - kin.tip_m) / step, kin.tip_jacobian[:, i], atol=1e-6)
        np.testing.assert_allclose((kin2.tip_axis - kin.tip_axis) / step, kin.tip_axis_jacobian[:, i], atol=1e-5)
        np.testing.assert_allclose((robot.rcm_error(kin2) - err) / step, robot.rcm_jacobian(kin)[:, i], atol=1e-5)


@pytest.mark.parametrize("seed", range(4))
def test_the_needle_pose_is_the_kinematics_positions_without_jacobians(robot: RobotModel, seed: int) -> None:
    q = np.random.default_rng(seed).uniform(-1, 1, 5) * np.array([2e-3, 2e-3, 2e-3, 0.05, 0.05])
    pose, kin = robot.needle_pose(q), robot.kinematics(q)
    for name in ("tip_m", "elbow_m", "shaft_origin_m", "shaft_axis"):
        np.testing.assert_array_equal(getattr(pose, name), getattr(kin, name), err_msg=name)
    np.testing.assert_array_equal(robot.rcm_error(pose), robot.rcm_error(kin))


def test_missing_tool_frame_is_named(robot_description: RobotDescription) -> None:
    bad = RobotDescription(robot_description.urdf, robot_description.trocar_m, frames=ToolFrames(tip="no_such_tip"))
    with pytest.raises(RobotModelError) as info:
        RobotModel(bad)
    assert "no_such_tip" in str(info.value) and "needle_elbow" in str(info.value)


def test_unparseable_urdf_is_refused() -> None:
    with pytest.raises(RobotModelError, match="URDF does not parse"):
        RobotModel(RobotDescription("<robot name='x'><joint", (0.0, 0.0, 0.0)))


@pytest.mark.parametrize(("trocar", "words"), [((0.0, 0.0), "trocar_m"), ((0.0, float("nan"), 0.0), "trocar_m")])
def test_bad_trocar_is_refused(trocar: tuple[float, ...], words: str) -> None:
    with pytest.raises(RobotModelError, match=words):
        RobotDescription(build_urdf(), trocar)  # type: ignore[arg-type]


def test_wrong_number_of_acceleration_limits(robot_description: RobotDescription) -> None:
    bad = RobotDescription(robot_description.urdf, robot_description.trocar_m, accel_limits=(1.0, 1.0))
    with pytest.raises(RobotModelError, match="2 acceleration limits for 5 joints"):
        RobotModel(bad)
