"""Navigate: planar visual servoing of the detected tip onto the goal pixel, at the current height.

With `height_mm` set, the tip first moves to that height above the nominal retina under the start or
under the goal, whichever is higher (by kinematics if the defocused tip cannot be found yet;
`max_lost_frames` counts from that height on) (rvc_bt.model.eye: the eye model a planner uses as a
prior; contact detection, not this height, decides where the vein is).
Each new frame gives the error between the goal and the tracked tip; the calibration turns it into a
robot-frame XY correction of where the tip was when that frame was taken, and the MPC drives there on the
horizontal plane (the paper: "the needle-tip is aligned with the clicked goal"). Success when the error
stays within `tolerance_px` for `settle_frames` frames and the robot has stopped.
"""

from __future__ import annotations

import numpy as np
import py_trees
from pydantic import Field

from rvc_bt.control.mpc import MotionRequest
from rvc_bt.control.path_constraint import PathConstraint
from rvc_bt.model.eye import EyeGeometry
from rvc_bt.plugins.base import PluginParams, Skill
from rvc_bt.skills.motion import drive

DESCENT_BAND_M = 20e-6  # "at the navigation height" within this


class NavigateParams(PluginParams):
    height_mm: float | None = Field(None, ge=0.15, le=3.0,
                                    description="navigate at this height above the nominal retina (mm), "
                                                "under the start or the goal, whichever is higher; "
                                                "default: the current height")
    tolerance_px: float = Field(0.3, gt=0, le=20, description="goal reached within this image error (px)")
    speed_mm_s: float = Field(1.0, gt=0, le=3.0, description="tip speed limit while navigating (mm/s)")
    settle_frames: int = Field(3, ge=1, le=30, description="consecutive frames within tolerance")
    max_lost_frames: int = Field(10, ge=1, le=300, description="fail after this many frames without the tip")
    timeout_s: float = Field(20.0, gt=0, le=300, description="fail when not settled within this time (s)")
    stopped_um_s: float = Field(5.0, gt=0, le=100, description="'stopped' means the tip slower than this (µm/s)")
    max_disagreement_px: float = Field(4.0, gt=0, le=50,
                                       description="ignore a tip estimate whose motion since the last accepted one "
                                                   "differs from the robot's own motion by more than this (px)")


class Navigate(Skill):
    """Aligns the tip with `shared['goal_px']` on a horizontal plane."""

    Params = NavigateParams
    params: NavigateParams
    requires = ("robot", "mpc", "model", "calibration")

    def start(self) -> None:
        ctx = self.context
        kin = ctx.kinematics()
        if self.params.height_mm is None:
            self._height_m = float(kin.tip_m[2])
        else:
            retina_m = float(EyeGeometry().retina_height_m(kin.tip_m[0], kin.tip_m[1]))
            self._height_m = retina_m + self.params.height_mm * 1e-3
            self._clear_goal(ctx.shared.get("goal_px"))
        self._plane = PathConstraint.plane(np.array([0.0, 0.0, self._height_m]), np.array([0.0, 0.0, 1.0]))
        self._target_xy = kin.tip_m[:2].copy()
        self._last_frame_seq = ctx.perception.tip_frame_seq
        self._settled = 0
        self._lost = 0
        self._rejected = 0
        self._accepted: tuple[np.ndarray, np.ndarray] | None = None
        self._started_s = ctx.now_s
        self._goal_seen = ctx.shared.get("goal_px")

    def _clear_goal(self, goal_px: object) -> None:
        """Raise the plane to `height_mm` above the nominal retina under the goal when that lies higher than
        under the start. The retina is a bowl (2 mm off its axis it is ~0.18 mm higher), and along the
        straight way there the highest retina is at one end, so the whole way keeps the clearance."""
        if self.params.height_mm is None or goal_px is None:
            return
        goal_xy = self.context.calibration.unproject(np.asarray(goal_px, dtype=float))
        retina_m = float(EyeGeometry().retina_height_m(goal_xy[0], goal_xy[1]))
        needed_m = retina_m + self.params.height_mm * 1e-3
        if needed_m > self._height_m:
            self._height_m = needed_m
            self._plane = PathConstraint.plane(np.array([0.0, 0.0, needed_m]), np.array([0.0, 0.0, 1.0]))

    def _update_target(self) -> float | None:
        """Fold a new tip estimate into the target; returns the image error (px) or None."""
        ctx = self.context
        p = ctx.perception
        if p.tip_frame_seq == self._last_frame_seq:
            return None
        self._last_frame_seq = p.tip_frame_seq
        goal = ctx.shared.get("goal_px")
        if goal is not None and goal != self._goal_seen:  # a new goal (the console): clear it too
            self._goal_seen = goal
            self._clear_goal(goal)
        if p.tip is None or p.tip.uv_px is None or goal is None:
            self._lost += 1
            self._settled = 0
            return None
        tip_then = ctx.model.kinematics(np.asarray(p.frame_q, dtype=float)).tip_m
        seen = np.asarray(p.tip.uv_px, dtype=float)
        predicted = np.asarray(ctx.calibration.project(tip_then), dtype=float)
        # The tracker may jump to the shadow or a vein edge for a frame: its motion must agree with the
        # robot's own (relative, so an imperfect calibration offset does not matter).
        if self._accepted is not None:
            seen0, predicted0 = self._accepted
            disagreement = float(np.hypot(*((seen - seen0) - (predicted - predicted0))))
            if disagreement > self.params.max_disagreement_px:
                self._rejected += 1
                ctx.shared["nav_rejected_frames"] = self._rejected
                if self._rejected < self.params.max_lost_frames:
                    return None
        self._accepted = (seen, predicted)
        self._rejected = 0
        self._lost = 0
        error = np.asarray(goal, dtype=float) - seen
        seen_xy = ctx.calibration.unproject(ctx.calibration.project(tip_then) + error)
        self._target_xy = np.asarray(seen_xy, dtype=float)
        err_px = float(np.hypot(*error))
        # A held-back frame (the tracker reports its prediction, not what it saw) never counts as settled:
        # a tip stuck on tissue is exactly when the prediction and the image part ways.
        self._settled = self._settled + 1 if err_px <= self.params.tolerance_px and not p.tip.held else 0
        ctx.shared["nav_error_px"] = round(err_px, 3)
        return err_px

    def step(self) -> py_trees.common.Status:
        ctx = self.context
        if ctx.shared.get("goal_px") is None:
            self.feedback_message = "no goal (WaitForGoal must run first)"
            return py_trees.common.Status.FAILURE
        self._update_target()
        # High above the retina (at home, 1.5 mm) a defocused tip can be too faint to find: the move to
        # the navigation height needs no image (kinematics, straight down onto a safe plane), and the tip
        # comes into focus on the way. Lost frames count once the tip is at that height.
        descending = abs(float(ctx.kinematics().tip_m[2]) - self._height_m) > DESCENT_BAND_M
        if self._lost >= self.params.max_lost_frames and not descending:
            self.feedback_message = f"tip not visible for {self._lost} frames"
            return py_trees.common.Status.FAILURE
        speed_m_s = float(np.linalg.norm(ctx.kinematics().tip_jacobian @ ctx.robot.dq))
        if self._settled >= self.params.settle_frames and speed_m_s * 1e6 <= self.params.stopped_um_s:
            self.feedback_message = f"aligned within {self.params.tolerance_px} px"
            ctx.robot.stop("navigate: aligned")
            ctx.shared["navigated_stamp_s"] = ctx.now_s
            return py_trees.common.Status.SUCCESS
        if ctx.now_s - self._started_s > self.params.timeout_s:
            self.feedback_message = f"not aligned within {self.params.timeout_s:g} s"
            return py_trees.common.Status.FAILURE
        target = np.array([self._target_xy[0], self._target_xy[1], self._height_m])
        off_plane = abs(float(ctx.kinematics().tip_m[2]) - self._height_m) > 5e-6
        path = PathConstraint.free() if off_plane else self._plane
        result = drive(ctx, MotionRequest(target, path, tip_speed_limit_m_s=self.params.speed_mm_s * 1e-3))
        if not result.ok:
            self.feedback_message = f"MPC {result.status.value}: {result.message}"
            return py_trees.common.Status.FAILURE
        if self._lost and descending:
            self.feedback_message = "descending to the navigation height; tip not visible yet"
        else:
            err = ctx.shared.get("nav_error_px")
            self.feedback_message = "waiting for the tip in a frame" if err is None else f"error {err} px"
        return py_trees.common.Status.RUNNING
