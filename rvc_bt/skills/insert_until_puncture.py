"""InsertUntilPuncture: advance along the needle's tip-segment axis until the puncture CNN confirms a puncture.

The axis is fixed at the start (the tip segment's direction from kinematics); the MPC keeps the tip on
that line. `max_depth_um` bounds the insertion: reaching it without a detection is a FAILURE, never a
push through the vein's lower wall. It refuses to start (FAILURE, no motion) unless a contact was detected
and the tip is still near it (`require_contact`).
"""

from __future__ import annotations

import numpy as np
import py_trees
from pydantic import Field

from rvc_bt.control.mpc import MotionRequest
from rvc_bt.control.path_constraint import PathConstraint
from rvc_bt.plugins.base import PluginParams, Skill
from rvc_bt.skills.motion import drive


class InsertUntilPunctureParams(PluginParams):
    speed_mm_s: float = Field(0.2, gt=0, le=0.5,
                              description="insertion speed along the tip axis (mm/s); `eval puncture` uses 0.2")
    max_depth_um: float = Field(300.0, gt=0, le=1000, description="fail when no puncture within this depth (µm)")
    require_contact: bool = Field(True, description="refuse to insert (FAILURE, no motion) unless a contact was "
                                                    "detected (`contact_tip_m`) and the tip is still near it")
    max_from_contact_um: float = Field(50.0, gt=0, le=500,
                                       description="with require_contact: how far the tip may be from the contact "
                                                   "point when the insertion starts (µm)")


class InsertUntilPuncture(Skill):
    """Inserts along the tip axis; records the puncture in `shared`."""

    Params = InsertUntilPunctureParams
    params: InsertUntilPunctureParams
    requires = ("robot", "mpc", "model", "puncture_detector")

    def start(self) -> None:
        ctx = self.context
        kin = ctx.kinematics()
        self._refusal = self._contact_problem(kin.tip_m)
        self._start_m = kin.tip_m.copy()
        self._axis = kin.tip_axis.copy()
        self._line = PathConstraint.line(self._start_m, self._axis)
        self._target = self._start_m + self._axis * self.params.max_depth_um * 1e-6
        ctx.puncture_detector.reset()
        ctx.perception.puncture_detected = False
        ctx.perception.puncture_probability = None
        self._errors_at_start = ctx.perception.errors
        ctx.shared.update(puncture_armed=True, puncture_detected=False, insertion_start_m=self._start_m.tolist(),
                          insertion_axis=self._axis.tolist(), insertion_depth_um=0.0)

    def _contact_problem(self, tip_m: np.ndarray) -> str:
        """Why inserting from here would be unsafe ("" when it is not): an insertion that starts without a
        detected contact (a reordered tree, a failed lowering) would push the needle on through air or tissue,
        and the CNN may then read anything as a puncture."""
        if not self.params.require_contact:
            return ""
        contact = self.context.shared.get("contact_tip_m")
        if contact is None:
            return "no contact detected before the insertion (lower until contact first)"
        away_um = float(np.linalg.norm(np.asarray(contact, float) - tip_m)) * 1e6
        if away_um > self.params.max_from_contact_um:
            return (f"the tip is {away_um:.0f} µm from the detected contact point (at most "
                    f"{self.params.max_from_contact_um:g} µm): lower until contact again")
        return ""

    def depth_m(self) -> float:
        return float((self.context.kinematics().tip_m - self._start_m) @ self._axis)

    def step(self) -> py_trees.common.Status:
        ctx = self.context
        if self._refusal:
            ctx.robot.stop("insert: refused")
            self.feedback_message = f"refused: {self._refusal}"
            return py_trees.common.Status.FAILURE
        depth = self.depth_m()
        ctx.shared["insertion_depth_um"] = round(depth * 1e6, 2)
        if ctx.perception.errors > self._errors_at_start:
            ctx.robot.stop("insert: detector fault")
            self.feedback_message = f"detector fault during insertion: {ctx.perception.last_error}"
            return py_trees.common.Status.FAILURE
        if ctx.perception.puncture_detected:
            ctx.robot.stop("insert: puncture")
            ctx.shared.update(puncture_detected=True, puncture_stamp_s=ctx.now_s,
                              puncture_tip_m=ctx.kinematics().tip_m.tolist())
            self.feedback_message = f"puncture at {depth * 1e6:.0f} µm"
            return py_trees.common.Status.SUCCESS
        if depth >= self.params.max_depth_um * 1e-6 - 1e-7:
            self.feedback_message = f"no puncture within {self.params.max_depth_um:.0f} µm"
            return py_trees.common.Status.FAILURE
        result = drive(ctx, MotionRequest(self._target, self._line, tip_speed_limit_m_s=self.params.speed_mm_s * 1e-3))
        if not result.ok:
            self.feedback_message = f"MPC {result.status.value}: {result.message}"
            return py_trees.common.Status.FAILURE
        prob = ctx.perception.puncture_probability
        self.feedback_message = f"inserting, {depth * 1e6:.0f} µm, p(puncture) {prob if prob is not None else 0:.2f}"
        return py_trees.common.Status.RUNNING

    def on_end(self, new_status: py_trees.common.Status) -> None:
        self.context.shared["puncture_armed"] = False
