"""Retract: back out along the needle's tip axis until the tip is `height_mm` above where it started lowering
(or above where it is now, when no lowering was recorded)."""

from __future__ import annotations

import numpy as np
import py_trees
from pydantic import Field

from rvc_bt.control.mpc import MotionRequest
from rvc_bt.control.path_constraint import PathConstraint
from rvc_bt.plugins.base import PluginParams, Skill
from rvc_bt.skills.motion import drive


class RetractParams(PluginParams):
    speed_mm_s: float = Field(0.5, gt=0, le=3.0, description="retraction speed (mm/s)")
    height_mm: float = Field(0.5, gt=0, le=5.0, description="rise this far above the contact point (mm)")
    tolerance_um: float = Field(2.0, gt=0, le=100, description="done when this close to the end point (µm)")


class Retract(Skill):
    """Moves back along the (insertion) tip axis, on a line, to a safe height."""

    Params = RetractParams
    params: RetractParams
    requires = ("robot", "mpc", "model")

    def start(self) -> None:
        ctx = self.context
        kin = ctx.kinematics()
        # A copy: the kinematics' arrays are read-only (shared by every reader of this tick), and an abort
        # before any insertion has no recorded axis, so it backs out along the current tip axis.
        axis = np.array(ctx.shared.get("insertion_axis", kin.tip_axis), dtype=float)
        axis = axis / np.linalg.norm(axis)
        reference_z = float(ctx.shared.get("contact_tip_m", kin.tip_m)[2])
        rise = reference_z + self.params.height_mm * 1e-3 - float(kin.tip_m[2])
        length = max(rise, 0.0) / max(-axis[2], 0.2)
        self._target = kin.tip_m - axis * length
        self._line = PathConstraint.line(kin.tip_m, axis)

    def step(self) -> py_trees.common.Status:
        ctx = self.context
        remaining = float(np.linalg.norm(ctx.kinematics().tip_m - self._target))
        if remaining <= self.params.tolerance_um * 1e-6:
            ctx.robot.stop("retract: done")
            self.feedback_message = "retracted"
            return py_trees.common.Status.SUCCESS
        result = drive(ctx, MotionRequest(self._target, self._line, tip_speed_limit_m_s=self.params.speed_mm_s * 1e-3))
        if not result.ok:
            self.feedback_message = f"MPC {result.status.value}: {result.message}"
            return py_trees.common.Status.FAILURE
        self.feedback_message = f"retracting, {remaining * 1e6:.0f} µm to go"
        return py_trees.common.Status.RUNNING
