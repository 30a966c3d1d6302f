"""Calibrate: fit the camera–robot map in the tree (the same procedure as `rvc-bt calibrate`).

Moves the tip through a small grid at working height with the MPC, localizes it in each frame, fits the
affine robot-XY → image map, and installs it in the context so later nodes (Navigate, the tracker's prior)
use it. Optionally saves it to a file. Fails when the residual is above `max_residual_px`.
"""

from __future__ import annotations

from pathlib import Path

import py_trees
from pydantic import Field

from rvc_bt.perception.calibration_routine import CalibrationRoutine, CalibrationSettings
from rvc_bt.plugins.base import PluginParams, Skill


class CalibrateParams(PluginParams):
    working_height_mm: float = Field(0.4, ge=0.15, le=3.0, description="height of the grid (mm, robot frame)")
    half_extent_mm: float = Field(0.8, gt=0.05, le=2.0, description="half size of the square grid (mm)")
    grid: int = Field(3, ge=2, le=7, description="grid points per side")
    max_residual_px: float = Field(0.5, gt=0, le=10, description="fail when the RMS residual is above this (px)")
    save_to: str | None = Field(None, description="write the calibration to this JSON file")


class Calibrate(Skill):
    """Runs the calibration pattern; on success `context.calibration` is the fitted map."""

    Params = CalibrateParams
    params: CalibrateParams
    requires = ("robot", "mpc", "camera")

    def start(self) -> None:
        ctx = self.context
        p = self.params
        settings = CalibrationSettings(working_height_m=p.working_height_mm * 1e-3,
                                       half_extent_m=p.half_extent_mm * 1e-3, grid=p.grid)
        cam = ctx.camera
        self._routine = CalibrationRoutine(ctx.mpc, cam.width, cam.height, cam.px_per_mm, settings)
        self._frame_seq = ctx.perception.frame.seq if ctx.perception.frame is not None else -1

    def step(self) -> py_trees.common.Status:
        ctx = self.context
        frame = ctx.perception.frame
        image = None
        if frame is not None and frame.seq != self._frame_seq:
            self._frame_seq = frame.seq
            image = frame.image
        dq = self._routine.tick(ctx.robot.q, ctx.robot.dq, image)
        ctx.robot.command(dq, reason="calibrate")
        progress = self._routine.progress
        if not self._routine.finished:
            done = len(progress.xy_m) + len(progress.skipped)
            self.feedback_message = f"point {done + 1}/{len(self._routine.targets)}"
            return py_trees.common.Status.RUNNING
        ctx.robot.stop("calibrate: done")
        result = self._routine.result
        if self._routine.failed or result is None:
            self.feedback_message = f"calibration failed: {progress.message}"
            return py_trees.common.Status.FAILURE
        if result.residual_px > self.params.max_residual_px:
            self.feedback_message = (f"calibration residual {result.residual_px:.3f} px is above "
                                     f"{self.params.max_residual_px} px")
            return py_trees.common.Status.FAILURE
        ctx.calibration = result
        ctx.shared["calibration_residual_px"] = round(result.residual_px, 4)
        if self.params.save_to:
            result.save(Path(self.params.save_to))
        self.feedback_message = progress.message
        return py_trees.common.Status.SUCCESS
