"""Navigate's plane clears the retina under the goal, not only under the start: the retina is a bowl, so a
goal 2 mm off the axis lies ~0.18 mm higher than the centre, and a plane 0.25 mm above the start's
retina passed only ~0.07 mm above it there, into the top of a 0.12 mm vein (seen on eye 90072: contact
while navigating, then a double puncture). Real RobotModel, calibration and py_trees skill; our RobotLink
with a small fake publisher."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from rvc_bt.executive.context import Context
from rvc_bt.executive.robot_link import RobotLink
from rvc_bt.model.eye import EyeGeometry
from rvc_bt.model.robot_model import RobotModel
from rvc_bt.perception.calibration import CameraRobotCalibration
from rvc_bt.perception.contact_ncc import NccContactDetector
from rvc_bt.perception.tip_tracker import TipTracker
from rvc_bt.skills.navigate import Navigate, NavigateParams
from rvc_bt.transport.codec import CameraInfo, RobotState


class NullPublisher:
    def put(self, _message: Any, **_kw: Any) -> None:
        pass


def _navigate(robot: RobotModel, goal_px: tuple[float, float] | None) -> tuple[Navigate, Context]:
    camera = CameraInfo(width=640, height=480, px_per_mm=136.33, frame_rate_hz=30.0, name="test")
    link = RobotLink(NullPublisher(), robot.nq)  # type: ignore[arg-type]
    link.begin_tick(RobotState(seq=0, stamp_s=0.0, q=tuple(robot.neutral()), dq=(0.0,) * robot.nq, mode="ok"))
    ctx = Context(robot=link, model=robot, mpc=None, camera=camera,  # type: ignore[arg-type]
                  calibration=CameraRobotCalibration.prior(640, 480, 136.33), tracker=TipTracker(),
                  contact_detector=NccContactDetector())
    if goal_px is not None:
        ctx.shared["goal_px"] = goal_px
    skill = Navigate("navigate", NavigateParams(height_mm=0.25))
    skill.context = ctx
    skill.start()
    return skill, ctx


@pytest.mark.parametrize("goal_px", [(524.0, 430.0), (20.0, 20.0), (600.0, 60.0)])
def test_the_plane_is_the_height_above_the_retina_under_the_goal_when_that_is_higher(
        robot: RobotModel, goal_px: tuple[float, float]) -> None:
    skill, ctx = _navigate(robot, goal_px)
    goal_xy = ctx.calibration.unproject(np.asarray(goal_px))
    retina_goal = float(EyeGeometry().retina_height_m(goal_xy[0], goal_xy[1]))
    start = ctx.kinematics().tip_m
    retina_start = float(EyeGeometry().retina_height_m(start[0], start[1]))
    assert retina_goal > retina_start + 0.1e-3  # an outer goal: the bowl rises
    assert skill._height_m == pytest.approx(retina_goal + 0.25e-3, abs=1e-9)
    # every point of the straight path is at least 0.25 mm above the retina (the bowl is convex)
    for s in np.linspace(0.0, 1.0, 21):
        xy = start[:2] + s * (goal_xy - start[:2])
        assert skill._height_m - float(EyeGeometry().retina_height_m(xy[0], xy[1])) >= 0.25e-3 - 1e-9


def test_a_goal_near_the_centre_keeps_the_start_height(robot: RobotModel) -> None:
    skill, ctx = _navigate(robot, (325.0, 236.0))
    start = ctx.kinematics().tip_m
    assert skill._height_m == pytest.approx(float(EyeGeometry().retina_height_m(start[0], start[1])) + 0.25e-3,
                                            abs=2e-6)


def test_without_a_goal_yet_the_start_height_is_used(robot: RobotModel) -> None:
    skill, ctx = _navigate(robot, None)
    start = ctx.kinematics().tip_m
    assert skill._height_m == pytest.approx(float(EyeGeometry().retina_height_m(start[0], start[1])) + 0.25e-3)


def test_a_held_back_tracker_frame_on_the_goal_does_not_count_as_settled(robot: RobotModel) -> None:
    """Eye 90072: the tip stuck on a vein, the tracker reported three predictions sitting on the goal,
    and Navigate stopped 3.4 px off. Measurements on the goal settle; held-back predictions do not."""
    from rvc_bt.perception.tip_tracker import TipEstimate

    skill, ctx = _navigate(robot, (330.0, 240.0))
    p = ctx.perception
    p.frame_q = tuple(robot.neutral())

    def feed(seq: int, held: bool) -> None:
        p.tip = TipEstimate((330.0, 240.0), (1.0, 0.0), 0.9, "tracking", 60.0, held=held)
        p.tip_frame_seq = seq
        skill._update_target()

    for seq in range(3):
        feed(seq, held=True)
    assert skill._settled == 0
    for seq in range(3, 6):
        feed(seq, held=False)
    assert skill._settled == 3
    feed(6, held=True)
    assert skill._settled == 0
