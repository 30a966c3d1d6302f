"""What skills and conditions receive in `setup(context=...)`: devices, models, detectors, shared state.

Skills read the latest perception and the robot state here and write what later nodes need (the goal,
the contact point, the insertion start) into `shared`, which snapshots show as the tree's entries.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rvc_bt.control.mpc import RcmMpc
from rvc_bt.executive.robot_link import RobotLink
from rvc_bt.model.robot_model import Kinematics, RobotModel
from rvc_bt.perception.calibration import CameraRobotCalibration
from rvc_bt.perception.contact_ncc import NccContactDetector, NccReading
from rvc_bt.perception.tip_tracker import TipEstimate, TipTracker
from rvc_bt.transport.codec import CameraInfo, Frame, Goal


@dataclass
class PerceptionState:
    """The latest outputs of the detectors (None until they produce one)."""

    frame: Frame | None = None
    frame_stamp_s: float = -np.inf
    tip: TipEstimate | None = None
    tip_frame_seq: int = -1
    frame_q: tuple[float, ...] = ()  # the robot configuration when the frame was taken
    contact: NccReading | None = None
    puncture_probability: float | None = None
    puncture_detected: bool = False
    frames_processed: int = 0
    errors: int = 0
    last_error: str = ""


@dataclass
class Context:
    """The executive's services for plug-ins (attribute names are what `Plugin.requires` lists)."""

    robot: RobotLink
    model: RobotModel
    mpc: RcmMpc
    camera: CameraInfo
    calibration: CameraRobotCalibration
    tracker: TipTracker
    contact_detector: NccContactDetector
    puncture_detector: Any = None  # rvc_bt.puncture.detector.PunctureDetector, loaded when the tree needs it
    goal_px: tuple[float, float] | None = None  # from --goal or the tree; the console's arrive on `goals`
    goal_picked: bool = False  # goal_px is the vein picker's (a centreline point already), not a person's
    latest_goal: Any = None  # callable returning the newest console Goal or None
    require_vein: bool = True  # a console click off the veins is refused (--allow-off-vein: accepted)
    perception: PerceptionState = field(default_factory=PerceptionState)
    _kinematics: tuple[Any, Kinematics] | None = field(default=None, repr=False)  # (state, its kinematics)
    shared: dict[str, Any] = field(default_factory=dict)

    @property
    def now_s(self) -> float:
        state = self.robot.state
        return 0.0 if state is None else state.stamp_s

    def kinematics(self) -> Kinematics:
        """Kinematics at the latest measured configuration: computed once per state (skills, conditions and
        the perception prior of one tick share it; its arrays are read-only so no caller can change it)."""
        state = self.robot.state
        cached = self._kinematics
        if state is not None and cached is not None and cached[0] is state:
            return cached[1]
        kin = self.model.kinematics(self.robot.q)
        for value in vars(kin).values():
            value.setflags(write=False)
        self._kinematics = (state, kin)
        return kin

    def console_goal(self) -> Goal | None:
        return self.latest_goal() if callable(self.latest_goal) else None

    def entries(self) -> dict[str, Any]:
        """The shared entries plus perception scores, JSON-ready, for snapshots and recordings."""
        out: dict[str, Any] = {k: _jsonable(v) for k, v in self.shared.items()}
        tip = self.perception.tip
        if tip is not None:
            out["tip_px"] = list(tip.uv_px) if tip.uv_px else None
            out["tip_confidence"] = _jsonable(round(tip.confidence, 3))
        if self.perception.contact is not None:
            out["ncc_score"] = _jsonable(self.perception.contact.score)
            out["ncc_drop"] = _jsonable(self.perception.contact.drop)
            out["ncc_gamma"] = self.contact_detector.settings.gamma
        roi = getattr(self.contact_detector, "_box", None) if self.contact_detector.armed else None
        if roi is not None:
            out["ncc_roi_px"] = list(roi)
        if self.perception.puncture_probability is not None:
            out["p_puncture"] = _jsonable(round(self.perception.puncture_probability, 4))
            rule = getattr(self.puncture_detector, "rule", None)
            if rule is not None:  # what the report draws the scores against (the rule the trial used)
                out["puncture_threshold"] = _jsonable(rule.threshold)
        return out


def _jsonable(value: Any, depth: int = 0) -> Any:
    """`value` as JSON can carry it, whatever a plug-in put in `shared`: non-finite numbers become None,
    arrays and tuples lists, mapping keys strings, and anything else (or anything nested deeper than
    _MAX_DEPTH) its repr, so a snapshot or a recording never fails to encode because of one entry."""
    if value is None or (isinstance(value, (bool, str, int)) and not isinstance(value, np.integer)):
        return value
    if isinstance(value, (float, np.floating)):
        return None if not np.isfinite(value) else round(float(value), 9)
    if isinstance(value, (np.integer, np.bool_)):
        return value.item()
    if depth >= _MAX_DEPTH:
        return repr(value)
    if isinstance(value, np.ndarray):
        return [_jsonable(v, depth + 1) for v in value.tolist()]
    if isinstance(value, (list, tuple)):
        return [_jsonable(v, depth + 1) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v, depth + 1) for k, v in value.items()}
    return repr(value)


_MAX_DEPTH = 20  # nesting of shared entries kept as structure; deeper (or cyclic) parts become their repr
