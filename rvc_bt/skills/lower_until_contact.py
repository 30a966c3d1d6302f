"""LowerUntilContact: lower the tip straight down (a line along -Z) until the NCC contact detector fires.

The detector's template is captured from the frame at the start (the needle at rest, paper eq. 1); each
frame's relative NCC drop is compared with γ (eq. 2). The robot stops in the tick the detection arrives.
Failing to see contact within `max_travel_mm` is a FAILURE (a missed contact), never a plunge.
"""

from __future__ import annotations

import numpy as np
import py_trees
from pydantic import Field

from rvc_bt.control.mpc import MotionRequest
from rvc_bt.control.path_constraint import PathConstraint
from rvc_bt.plugins.base import PluginParams, Skill
from rvc_bt.skills.motion import drive

DOWN = np.array([0.0, 0.0, -1.0])


class LowerUntilContactParams(PluginParams):
    speed_mm_s: float = Field(0.1, gt=0, le=0.5, description="lowering speed (mm/s)")
    max_travel_mm: float = Field(2.5, gt=0, le=5.0, description="fail when no contact within this travel (mm)")
    max_invalid_frames: int = Field(3, ge=1, le=30,
                                    description="fail when the armed detector gives no valid reading this many frames")


class LowerUntilContact(Skill):
    """Moves down until contact; records the contact point in `shared['contact_tip_m']`."""

    Params = LowerUntilContactParams
    params: LowerUntilContactParams
    requires = ("robot", "mpc", "model", "contact_detector")

    def start(self) -> None:
        ctx = self.context
        kin = ctx.kinematics()
        self._start_m = kin.tip_m.copy()
        self._line = PathConstraint.line(self._start_m, DOWN)
        self._target = self._start_m + DOWN * self.params.max_travel_mm * 1e-3
        self._armed = False
        self._errors_at_start = ctx.perception.errors
        self._last_seq = ctx.perception.tip_frame_seq
        self._invalid = 0
        ctx.shared["contact_detected"] = False
        ctx.contact_detector.reset()
        ctx.perception.contact = None

    def _arm(self) -> bool:
        ctx = self.context
        p = ctx.perception
        if p.frame is None or p.tip is None or p.tip.uv_px is None:
            return False
        speed_um_per_frame = self.params.speed_mm_s * 1e3 / ctx.camera.frame_rate_hz
        reading = ctx.contact_detector.start(p.frame.image, p.tip.uv_px, p.tip.axis_uv or (1.0, 0.0),
                                             speed_um_per_frame=speed_um_per_frame)
        self._armed = reading.valid
        if not reading.valid:
            self.feedback_message = f"contact template refused: {reading.reason}"
        return self._armed

    def step(self) -> py_trees.common.Status:
        ctx = self.context
        if not self._armed and not self._arm():
            ctx.robot.stop("lower: waiting for a template")
            if "refused" in self.feedback_message:
                return py_trees.common.Status.FAILURE
            self.feedback_message = "waiting for a frame with the tip to capture the template"
            return py_trees.common.Status.RUNNING
        reading = ctx.perception.contact
        fault = self._detector_fault()
        if fault:
            ctx.robot.stop("lower: contact detector fault")
            self.feedback_message = fault
            return py_trees.common.Status.FAILURE
        if reading is not None and reading.contact:
            ctx.robot.stop("lower: contact")
            tip = ctx.kinematics().tip_m
            ctx.shared.update(contact_detected=True, contact_tip_m=tip.tolist(), contact_stamp_s=ctx.now_s,
                              contact_travel_um=round(float(self._start_m[2] - tip[2]) * 1e6, 2))
            self.feedback_message = f"contact (NCC drop {reading.drop:.3f})"
            return py_trees.common.Status.SUCCESS
        travelled = float(self._start_m[2] - ctx.kinematics().tip_m[2])
        if travelled >= self.params.max_travel_mm * 1e-3 - 1e-6:
            self.feedback_message = f"no contact within {self.params.max_travel_mm} mm"
            return py_trees.common.Status.FAILURE
        result = drive(ctx, MotionRequest(self._target, self._line, tip_speed_limit_m_s=self.params.speed_mm_s * 1e-3))
        if not result.ok:
            self.feedback_message = f"MPC {result.status.value}: {result.message}"
            return py_trees.common.Status.FAILURE
        drop = reading.drop if reading is not None and reading.valid else float("nan")
        self.feedback_message = f"lowering, {travelled * 1e6:.0f} µm, NCC drop {drop:.3f}"
        return py_trees.common.Status.RUNNING

    def _detector_fault(self) -> str:
        """Why lowering must stop blind: the detector raised, or its readings stayed invalid (else '')."""
        p = self.context.perception
        if p.errors > self._errors_at_start:
            return f"contact detector fault: {p.last_error}"
        if p.tip_frame_seq != self._last_seq:
            self._last_seq = p.tip_frame_seq
            reading = p.contact
            self._invalid = self._invalid + 1 if reading is None or not reading.valid else 0
        if self._invalid >= self.params.max_invalid_frames:
            reason = p.contact.reason if p.contact is not None else "no reading"
            return f"contact detector gave no valid reading for {self._invalid} frames ({reason})"
        return ""

    def on_end(self, new_status: py_trees.common.Status) -> None:
        if new_status != py_trees.common.Status.SUCCESS:
            self.context.contact_detector.reset()
