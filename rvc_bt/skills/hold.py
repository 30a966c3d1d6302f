"""Hold: keep the needle still (zero velocity every tick) for the infusion time."""

from __future__ import annotations

import py_trees
from pydantic import Field

from rvc_bt.plugins.base import PluginParams, Skill


class HoldParams(PluginParams):
    duration_s: float = Field(2.0, ge=0, le=600, description="how long to hold still (s)")


class Hold(Skill):
    """Zero velocity until `duration_s` of (simulated or wall) time has passed."""

    Params = HoldParams
    params: HoldParams

    def start(self) -> None:
        self._started_s = self.context.now_s

    def step(self) -> py_trees.common.Status:
        ctx = self.context
        ctx.robot.stop("hold")
        held = ctx.now_s - self._started_s
        if held >= self.params.duration_s - 1e-9:
            self.feedback_message = f"held {held:.1f} s"
            return py_trees.common.Status.SUCCESS
        self.feedback_message = f"holding {held:.1f} / {self.params.duration_s:.1f} s"
        return py_trees.common.Status.RUNNING
