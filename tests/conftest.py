"""Shared fixtures: the simulated robot's description and model (tests may read sim/; rvc_bt may not)."""

from __future__ import annotations

import pytest
import structlog

from rvc_bt.model.description import RobotDescription
from rvc_bt.model.robot_model import RobotModel
from sim.robot_description import NeedleRobotSpec, acceleration_limits, build_urdf


@pytest.fixture(autouse=True)
def _no_logger_cache() -> None:
    structlog.configure(cache_logger_on_first_use=False)


@pytest.fixture(scope="session")
def robot_spec() -> NeedleRobotSpec:
    return NeedleRobotSpec()


@pytest.fixture(scope="session")
def robot_description(robot_spec: NeedleRobotSpec) -> RobotDescription:
    return RobotDescription(build_urdf(robot_spec), tuple(robot_spec.eye.trocar_m),
                            accel_limits=tuple(acceleration_limits(robot_spec)))


@pytest.fixture(scope="session")
def robot(robot_description: RobotDescription) -> RobotModel:
    return RobotModel(robot_description)
