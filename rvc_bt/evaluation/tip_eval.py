"""`eval tip`: how far the tracker's tip is from the true tip, on every frame of simulated procedures.

Each run (a new eye per seed) descends from home to working height, visits random waypoints across the
view at 0.25–0.5 mm, moves over a goal on a vein and lowers onto it until 20 µm past true contact — so the
frames cover defocus, the shadow, illumination drift, veins under the tip and the deflection at contact.
The tracker gets only the frame and a prior from the robot's kinematics through the camera-info map.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rvc_bt.control.path_constraint import PathConstraint
from rvc_bt.evaluation.harness import SimHarness, Step
from rvc_bt.evaluation.moves import hold, move_tip
from rvc_bt.perception.calibration import CameraRobotCalibration
from rvc_bt.perception.tip_tracker import TipPrior, TipTracker
from rvc_bt.stats import summarize

WORKING_HEIGHT_M = 0.3e-3
LOWER_SPEED_M_S = 0.2e-3
PUSH_PAST_CONTACT_M = 20e-6
WORKING_BAND_M = 0.5e-3  # frames with the tip at or below this height also get their own statistic


@dataclass
class TipScore:
    """Per-frame results of the tip evaluation."""

    errors_px: list[float] = field(default_factory=list)
    heights_m: list[float] = field(default_factory=list)  # tip Z of each scored frame (kinematic)
    frame_ms: list[float] = field(default_factory=list)
    frames: int = 0
    lost: int = 0
    runs: list[dict[str, Any]] = field(default_factory=list)


class _FrameScorer:
    """Runs the tracker on each new frame and compares it with that step's true tip pixel."""

    def __init__(self, h: SimHarness, score: TipScore) -> None:
        self.h, self.score = h, score
        self.tracker = TipTracker()
        cam = h.camera
        self.map = CameraRobotCalibration.prior(cam.width, cam.height, cam.px_per_mm)

    def __call__(self, step: Step) -> bool:
        if step.frame is None or "tip_px" not in step.truth:
            return False
        kin = self.h.robot.kinematics(step.q)
        prior = TipPrior(tuple(self.map.project(kin.tip_m)), self.map.direction(kin.tip_axis))
        started = time.perf_counter()
        estimate = self.tracker.update(step.frame.image, prior)
        self.score.frame_ms.append((time.perf_counter() - started) * 1e3)
        self.score.frames += 1
        if estimate.uv_px is None:
            self.score.lost += 1
        else:
            u, v = step.truth["tip_px"]
            self.score.errors_px.append(float(np.hypot(estimate.uv_px[0] - u, estimate.uv_px[1] - v)))
            self.score.heights_m.append(float(kin.tip_m[2]))
        return False


def run_tip_procedure(h: SimHarness, rng: np.random.Generator, score: TipScore, waypoints: int = 3) -> None:
    """One procedure on the harness's current eye (see the module docstring)."""
    scorer = _FrameScorer(h, score)
    up = np.array([0.0, 0.0, 1.0])
    first = np.array([rng.uniform(-1.0e-3, 1.5e-3), rng.uniform(-1.0e-3, 1.0e-3), WORKING_HEIGHT_M])
    move_tip(h, first, speed_m_s=2e-3, on_step=scorer, tolerance_m=5e-6, max_steps=600)
    for _ in range(waypoints):
        point = np.array([rng.uniform(-1.2e-3, 1.8e-3), rng.uniform(-1.2e-3, 1.2e-3), rng.uniform(0.25e-3, 0.5e-3)])
        move_tip(h, point, speed_m_s=1.5e-3, on_step=scorer, tolerance_m=5e-6, max_steps=400)
    goals = h.scene(3)["goal_candidates_px"]
    if goals:
        cam = h.camera
        gxy = CameraRobotCalibration.prior(cam.width, cam.height, cam.px_per_mm).unproject(np.asarray(goals[0]))
        above = np.array([gxy[0], gxy[1], WORKING_HEIGHT_M])
        move_tip(h, above, speed_m_s=1.5e-3, on_step=scorer, max_steps=400, tolerance_m=5e-6)
        contact_z: list[float] = []

        def lower(step: Step) -> bool:
            scorer(step)
            if step.truth.get("needle_state") != "free" and not contact_z:
                contact_z.append(float(h.robot.kinematics(step.q).tip_m[2]))
            return bool(contact_z) and float(h.robot.kinematics(step.q).tip_m[2]) < contact_z[0] - PUSH_PAST_CONTACT_M

        here = h.robot.kinematics(h.last.q).tip_m
        floor = here - np.array([0.0, 0.0, WORKING_HEIGHT_M + 0.3e-3])
        move_tip(h, floor, speed_m_s=LOWER_SPEED_M_S, path=PathConstraint.line(here, up), on_step=lower,
                 max_steps=int(0.7e-3 / LOWER_SPEED_M_S * 60))
        hold(h, 6, on_step=scorer)


def evaluate_tip(runs: int, seed: int, connect: tuple[str, ...] = (), waypoints: int = 3) -> dict[str, Any]:
    """`runs` procedures on eyes `seed`, `seed+1`, …; the `eval tip` JSON summary (blocks; minutes)."""
    score = TipScore()
    started = time.perf_counter()
    with SimHarness(seed, connect=connect) as h:
        for i in range(runs):
            before = (score.frames, len(score.errors_px))
            if i:
                h.reset(seed + i)
            run_tip_procedure(h, np.random.default_rng([seed + i, 0x71B]), score, waypoints)
            errs = score.errors_px[before[1]:]
            score.runs.append({"seed": seed + i, "frames": score.frames - before[0],
                               "median_px": float(np.median(errs)) if errs else None,
                               "max_px": float(np.max(errs)) if errs else None})
    return {"runs": runs, "seed": seed, "frames": score.frames, "lost": score.lost,
            "error_px": summarize(score.errors_px),
            "error_px_working_band": summarize(e for e, z in zip(score.errors_px, score.heights_m, strict=True)
                                               if z <= WORKING_BAND_M),
            "working_band_m": WORKING_BAND_M, "frame_ms": summarize(score.frame_ms),
            "per_run": score.runs, "wall_s": time.perf_counter() - started}
