"""WaitForGoal: obtain the goal pixel (tree parameter, `--goal`, or a click in the console) and check it.

A goal off the image is refused with FAILURE and a message naming it; a console click that misses every
vein of the latest frame is refused and the skill keeps waiting for another (unless --allow-off-vein; the
run checks a goal from the tree or `--goal` before anything moves). A goal on a vein moves to the nearest
point of its centreline (a click beside the dark edge would put the tip on the retina next to the vein);
`goal_given_px` keeps the click. The goal lands in
`context.shared["goal_px"]` for Navigate. While it waits for a click it is `waiting_for_operator`: the
executive leaves that time out of the procedure's time budget, and its own timeout is in wall-clock seconds.
"""

from __future__ import annotations

import math
import time
from typing import Annotated

import py_trees
from pydantic import Field

from rvc_bt.executive.goal_picker import snap_to_vein
from rvc_bt.log import get_logger
from rvc_bt.plugins.base import PluginParams, Skill

#: A goal coordinate: any finite number (whether it is on the image is checked when the trial starts).
FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]

_log = get_logger("skill.wait_for_goal")


class WaitForGoalParams(PluginParams):
    goal_px: tuple[FiniteFloat, FiniteFloat] | None = Field(
        None, description="goal pixel (u, v); default: --goal or console")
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
        self._refused_click: tuple[tuple[float, float], float] | None = None  # (goal, stamp) of a miss
        self._refused_why = ""  # why that click was refused: off the image (margin) or not on a vein

    def _on_image(self, goal: tuple[float, float]) -> str:
        cam = self.context.camera
        m = self.params.margin_px
        u, v = goal
        if not (m <= u <= cam.width - 1 - m and m <= v <= cam.height - 1 - m):
            return (f"goal ({u:.1f}, {v:.1f}) px is off the {cam.width}x{cam.height} image "
                    f"(or within {m:.0f} px of its border)")
        return ""

    def _on_the_vein(self, goal: tuple[float, float]) -> tuple[float, float] | None:
        """The goal moved onto its vein's centreline in the latest frame, None when it is on no vein; the goal
        as given with --allow-off-vein (or before any frame)."""
        frame = self.context.perception.frame
        if not self.context.require_vein or frame is None:
            return goal
        return snap_to_vein(frame.image, goal)

    def step(self) -> py_trees.common.Status:
        ctx = self.context
        goal = self.params.goal_px or ctx.goal_px
        console = ctx.console_goal()
        if console is not None and console.stamp_s >= 0 and goal is None:
            click = (console.u_px, console.v_px)
            if (click, console.stamp_s) != self._refused_click:
                off_image = self._on_image(click)
                if off_image or self._on_the_vein(click) is None:  # refused: the skill keeps waiting
                    self._refused_click = (click, console.stamp_s)
                    self._refused_why = off_image or "not on a vein"
                    _log.warning("goal_refused", goal_px=[round(c, 1) for c in click], why=self._refused_why)
                else:
                    goal = click
        self.waiting_for_operator = goal is None
        if goal is None:
            if time.monotonic() - self._started_wall_s > self.params.timeout_s:
                self.waiting_for_operator = False
                self.feedback_message = f"no goal within {self.params.timeout_s:g} s"
                return py_trees.common.Status.FAILURE
            self.feedback_message = "waiting for a goal (click the console or pass --goal X,Y)"
            if self._refused_click is not None:
                (u, v), _ = self._refused_click
                if self._refused_why != "not on a vein":
                    self.feedback_message = f"click refused: {self._refused_why}: click inside the image"
                else:
                    self.feedback_message = (f"click ({u:.1f}, {v:.1f}) px is not on a vein (no vessel within "
                                             "4 px): click on a vein (or run with --allow-off-vein)")
            return py_trees.common.Status.RUNNING
        problem = self._on_image(goal)
        if problem:
            self.feedback_message = problem
            return py_trees.common.Status.FAILURE
        given = (float(goal[0]), float(goal[1]))
        picked = ctx.goal_picked and self.params.goal_px is None  # the picker's centreline point: kept as is
        snapped = given if picked else self._on_the_vein(given)
        if snapped is None:  # the run checked --goal and the tree's goal on the first frame: the eye moved since
            self.feedback_message = (f"goal ({given[0]:.1f}, {given[1]:.1f}) px is not on a vein in the latest frame "
                                     "(or run with --allow-off-vein)")
            return py_trees.common.Status.FAILURE
        ctx.shared["goal_px"] = [snapped[0], snapped[1]]
        self.feedback_message = f"goal ({snapped[0]:.1f}, {snapped[1]:.1f}) px"
        if snapped != given:
            gap = math.hypot(snapped[0] - given[0], snapped[1] - given[1])
            ctx.shared["goal_given_px"] = [given[0], given[1]]
            self.feedback_message += f", {gap:.1f} px from ({given[0]:.1f}, {given[1]:.1f}): the vein's centreline"
            _log.info("goal_snapped", goal_given_px=[round(c, 1) for c in given],
                      goal_px=[round(c, 1) for c in snapped], moved_px=round(gap, 1))
        return py_trees.common.Status.SUCCESS
