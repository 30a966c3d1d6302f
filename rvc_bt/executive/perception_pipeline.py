"""Per-frame perception for the executive: track the tip (prior from kinematics through the image map),
feed the armed contact and puncture detectors, and store the results in the context.

A detector that raises is caught here: the error is logged and counted, the reading is left invalid, and
the conditions that read it fail safe; it never crashes the trial.
"""

from __future__ import annotations

import numpy as np

from rvc_bt.executive.context import Context
from rvc_bt.log import get_logger
from rvc_bt.perception.tip_tracker import TipPrior
from rvc_bt.transport.codec import Frame, RobotState

_log = get_logger("perception")
TRACEBACKS_LOGGED = 3  # a detector fault logs its traceback the first few times, then one line per frame


class PerceptionPipeline:
    """Callable on each new frame (from the executive loop, main thread)."""

    def __init__(self, context: Context) -> None:
        self.context = context

    def prior(self, state: RobotState) -> TipPrior:
        """Where the robot's kinematics says the tip is, and which way its tip segment points, in pixels."""
        ctx = self.context
        if getattr(ctx.robot, "state", None) is state:  # this tick's state: the tick's shared kinematics
            kin = ctx.kinematics()
        else:
            kin = ctx.model.kinematics(np.asarray(state.q, dtype=float))
        uv = ctx.calibration.project(kin.tip_m)
        return TipPrior((float(uv[0]), float(uv[1])), ctx.calibration.direction(kin.tip_m - kin.elbow_m))

    def __call__(self, frame: Frame, state: RobotState) -> None:
        ctx = self.context
        p = ctx.perception
        p.frame = frame
        p.frame_stamp_s = frame.stamp_s
        p.frames_processed += 1
        try:
            prior = self.prior(state)
            p.tip = ctx.tracker.update(frame.image, prior)
            p.tip_frame_seq = frame.seq
            p.frame_q = state.q
            if ctx.contact_detector.armed:
                p.contact = ctx.contact_detector.update(frame.image)
            detector = ctx.puncture_detector
            if detector is not None and ctx.shared.get("puncture_armed"):
                # Never blind while inserting: a frame that lost the tip (pressed into the wall, or the pop
                # itself) is still read, around where the tracker expects the tip from the kinematics.
                at = p.tip.uv_px if p.tip is not None and p.tip.uv_px else ctx.tracker.predict(prior)
                reading = detector.update(frame.image, at)
                p.puncture_probability = reading.probability
                p.puncture_detected = reading.detected
        except Exception as exc:  # a detector fault must not crash the trial: conditions fail safe
            p.errors += 1
            p.last_error = f"{type(exc).__name__}: {exc}"
            if p.errors <= TRACEBACKS_LOGGED:  # where it came from, for the report; then one line each
                _log.exception("perception_error", error=p.last_error, frame_seq=frame.seq)
            else:
                _log.error("perception_error", error=p.last_error, frame_seq=frame.seq)
