"""The executive's per-frame perception: the puncture detector is never blind while inserting."""

from __future__ import annotations

from typing import Any

import numpy as np

from rvc_bt.executive.context import Context
from rvc_bt.executive.perception_pipeline import PerceptionPipeline
from rvc_bt.model.robot_model import RobotModel
from rvc_bt.perception.calibration import CameraRobotCalibration
from rvc_bt.perception.contact_ncc import NccContactDetector
from rvc_bt.perception.tip_tracker import TipEstimate, TipPrior, TipTracker
from rvc_bt.transport.codec import CameraInfo, Frame, RobotState


class LostTracker(TipTracker):
    """Our tracker with a known offset filter, losing the tip in every frame (a tip pressed into a wall)."""

    def __init__(self, offset_px: tuple[float, float] | None) -> None:
        super().__init__()
        self._offset = None if offset_px is None else np.asarray(offset_px, dtype=float)

    def update(self, image_bgr: Any, prior: TipPrior | None = None) -> TipEstimate:
        return TipEstimate(None, None, 0.0, "lost")


class RecordingDetector:
    """A puncture detector stand-in that records where it was asked to look."""

    def __init__(self) -> None:
        self.calls: list[tuple[float, float]] = []

    def update(self, image: Any, tip_px: tuple[float, float]) -> Any:
        self.calls.append((float(tip_px[0]), float(tip_px[1])))
        return type("Reading", (), {"probability": 0.1, "detected": False})()


def _context(robot: RobotModel, tracker: TipTracker, detector: RecordingDetector, armed: bool) -> Context:
    camera = CameraInfo(width=640, height=480, px_per_mm=136.33, frame_rate_hz=30.0, name="test")
    ctx = Context(robot=None, model=robot, mpc=None, camera=camera,  # type: ignore[arg-type]
                  calibration=CameraRobotCalibration.prior(640, 480, 136.33), tracker=tracker,
                  contact_detector=NccContactDetector(), puncture_detector=detector)
    ctx.shared["puncture_armed"] = armed
    return ctx


def _frame_and_state(robot: RobotModel) -> tuple[Frame, RobotState]:
    image = np.zeros((480, 640, 3), np.uint8)
    frame = Frame(seq=3, stamp_s=0.1, width=640, height=480, encoding="bgr8", px_per_mm=136.33, image=image)
    return frame, RobotState(seq=6, stamp_s=0.1, q=(0.0,) * robot.nq, dq=(0.0,) * robot.nq, mode="ok")


def test_a_lost_tip_is_still_read_where_the_tracker_expects_it(robot: RobotModel) -> None:
    detector = RecordingDetector()
    ctx = _context(robot, LostTracker((2.5, -1.0)), detector, armed=True)
    pipeline = PerceptionPipeline(ctx)
    frame, state = _frame_and_state(robot)
    pipeline(frame, state)
    prior = pipeline.prior(state)
    assert ctx.perception.tip is not None and ctx.perception.tip.uv_px is None  # the tracker lost it
    assert detector.calls == [(prior.uv_px[0] + 2.5, prior.uv_px[1] - 1.0)]
    assert ctx.perception.puncture_probability == 0.1 and ctx.perception.errors == 0


def test_without_an_offset_yet_the_kinematic_prior_is_read(robot: RobotModel) -> None:
    detector = RecordingDetector()
    ctx = _context(robot, LostTracker(None), detector, armed=True)
    pipeline = PerceptionPipeline(ctx)
    frame, state = _frame_and_state(robot)
    pipeline(frame, state)
    assert detector.calls == [pipeline.prior(state).uv_px]


def test_a_disarmed_detector_is_not_run(robot: RobotModel) -> None:
    detector = RecordingDetector()
    ctx = _context(robot, LostTracker(None), detector, armed=False)
    frame, state = _frame_and_state(robot)
    PerceptionPipeline(ctx)(frame, state)
    assert detector.calls == []
