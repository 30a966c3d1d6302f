"""WaitForGoal: obtain the goal pixel (tree parameter, `--goal`, or a click in the console) and check it.

A goal off the image is refused with FAILURE and a message naming it. The goal lands in
`context.shared["goal_px"]` for Navigate. While it waits for a click it is `waiting_for_operator`: the
executive leaves that time out of the procedure's time budget, and its own timeout is in wall-clock seconds.
"""

from __future__ import annotations

import time

import py_trees
from pydantic import Field

from rvc_bt.plugins.base import PluginParams, Skill


class WaitForGoalParams(PluginParams):
    goal_px: tuple[float, float] | None = Field(None, description="goal pixel (u, v); default: --goal or console")
    timeout_s: float = Field(120.0, gt=0, le=3600,
                             description="how long to wait for a console click (wall-clock s, as a person clicks)")
    margin_px: float = Field(20.0, ge=0, le=200, description="a goal closer than this to the border is refused")


class WaitForGoal(Skill):
    """Holds the robot still until a valid goal is known."""

    Params = WaitForGoalParams
    params: WaitForGoalParams

    def start(self) -> None:
        # Wall clock: a person clicks in real seconds, while a lockstep simulation runs ~10x faster.
        self._started_wall_s = time.monotonic()

    def _on_image(self, goal: tuple[float, float]) -> str:
        cam = self.context.camera
        m = self.params.margin_px
        u, v = goal
        if not (m <= u <= cam.width - 1 - m and m <= v <= cam.height - 1 - m):
            return (f"goal ({u:.1f}, {v:.1f}) px is off the {cam.width}x{cam.height} image "
                    f"(or within {m:.0f} px of its border)")
        return ""

    def step(self) -> py_trees.common.Status:
        ctx = self.context
        goal = self.params.goal_px or ctx.goal_px
        console = ctx.console_goal()
        if console is not None and console.stamp_s >= 0 and goal is None:
            goal = (console.u_px, console.v_px)
        self.waiting_for_operator = goal is None
        if goal is None:
            if time.monotonic() - self._started_wall_s > self.params.timeout_s:
                self.waiting_for_operator = False
                self.feedback_message = f"no goal within {self.params.timeout_s:g} s"
                return py_trees.common.Status.FAILURE
            self.feedback_message = "waiting for a goal (click the console or pass --goal X,Y)"
            return py_trees.common.Status.RUNNING
        problem = self._on_image(goal)
        if problem:
            self.feedback_message = problem
            return py_trees.common.Status.FAILURE
        ctx.shared["goal_px"] = [float(goal[0]), float(goal[1])]
        self.feedback_message = f"goal ({goal[0]:.1f}, {goal[1]:.1f}) px"
        return py_trees.common.Status.SUCCESS
