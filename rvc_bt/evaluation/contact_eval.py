"""`eval contact` and the γ calibration runs: simulated lowerings onto veins, stopped by the NCC detector.

Each run (a new eye per seed) moves the tip over a goal on a vein at the approach height (the executive's
eye model's retina height there + `approach_m`), captures the NCC template from the tracked tip, lowers
along -Z on a line at `speed_m_s`, and stops the robot the step the detector fires. Truth then says how
far the nominal tip travelled in Z after the true contact (`overshoot_um`), whether it fired before any
contact (`false_contact`) or never fired before the safety cap / a puncture (`missed`). Every frame's NCC
drop is kept with its truth label, so `calibrate-contact` can choose γ from the same runs.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from rvc_bt.control.path_constraint import PathConstraint
from rvc_bt.errors import DeviceError
from rvc_bt.evaluation.harness import SimHarness, Step
from rvc_bt.evaluation.moves import hold, move_tip
from rvc_bt.log import get_logger
from rvc_bt.model.eye import EyeGeometry
from rvc_bt.perception.calibration import CameraRobotCalibration
from rvc_bt.perception.contact_ncc import NccContactDetector, NccSettings
from rvc_bt.perception.tip_tracker import TipPrior, TipTracker
from rvc_bt.stats import summarize

LOWER_SPEED_M_S = 0.1e-3  # see docs/perception.md: overshoot vs duration
APPROACH_M = 0.25e-3  # start of the slow lowering above the modelled retina (veins reach 0.12 mm)
SAFETY_TRAVEL_M = 60e-6  # evaluation stops a lowering this far past true contact (counted as missed)
STOP_HOLD_STEPS = 12
_log = get_logger("eval.contact")


@dataclass
class LoweringRun:
    """One lowering: the outcome, truth metrics and the per-frame NCC trace (drop, in contact?, travel µm)."""

    seed: int
    device_error: bool = False  # the run broke off (device stalled); not counted as missed
    fired: bool = False
    false_contact: bool = False
    missed: bool = False
    punctured: bool = False
    overshoot_um: float = math.nan
    duration_s: float = math.nan  # simulated lowering time; NaN (left out of the statistic) when none ran
    note: str = ""
    drops: list[float] = field(default_factory=list)
    in_contact: list[bool] = field(default_factory=list)
    travel_um: list[float] = field(default_factory=list)
    ncc_ms: list[float] = field(default_factory=list)


def run_lowering(h: SimHarness, settings: NccSettings, speed_m_s: float = LOWER_SPEED_M_S,
                 approach_m: float = APPROACH_M, stop_on_contact: bool = True, oracle: bool = False) -> LoweringRun:
    """One lowering on the harness's current eye (see the module docstring); blocks a few seconds.

    `oracle=True` fires on the first frame at or after the TRUE contact instead of the detector's verdict:
    it measures the pipeline's latency floor (frame period + device latency + braking) at this speed.
    """
    run = LoweringRun(seed=h.seed)
    cam = h.camera
    cal = CameraRobotCalibration.prior(cam.width, cam.height, cam.px_per_mm)
    goals = h.scene(3)["goal_candidates_px"]
    if not goals:
        run.missed, run.note = True, "no goal candidates in this eye"
        return run
    gxy = cal.unproject(np.asarray(goals[0], dtype=np.float64))
    eye = EyeGeometry(trocar_m=np.asarray(h.description.trocar_m, dtype=np.float64))
    start_z = float(eye.retina_height_m(gxy[0], gxy[1])) + approach_m
    above = np.array([gxy[0], gxy[1], start_z])
    move_tip(h, above, speed_m_s=2e-3, max_steps=600, tolerance_m=3e-6)
    step = hold(h, 2)
    while step.frame is None:
        step = h.step(np.zeros(h.robot.nq))
    tracker = TipTracker()
    kin = h.robot.kinematics(step.q)
    estimate = tracker.update(step.frame.image, TipPrior(tuple(cal.project(kin.tip_m)),
                                                          cal.direction(kin.tip_axis)))
    if estimate.uv_px is None:
        run.missed, run.note = True, "tip not found when lowering starts"
        return run
    detector = NccContactDetector(settings)
    armed = detector.start(step.frame.image, estimate.uv_px, estimate.axis_uv or (1.0, 0.0),
                           speed_um_per_frame=speed_m_s * 1e6 / cam.frame_rate_hz)  # as LowerUntilContact
    if not armed.valid:
        run.missed, run.note = True, f"detector not armed: {armed.reason}"
        return run
    started_s = step.state.stamp_s

    def on_step(s: Step) -> bool:
        metrics = s.truth.get("metrics", {})
        touched = metrics.get("first_contact_s") is not None
        travel = float(metrics.get("z_travel_after_contact_m", 0.0))
        if metrics.get("first_puncture_s") is not None:
            run.punctured = True
        if s.frame is not None:
            t0 = time.perf_counter()
            reading = detector.update(s.frame.image)
            run.ncc_ms.append((time.perf_counter() - t0) * 1e3)
            run.drops.append(reading.drop)
            run.in_contact.append(touched)
            run.travel_um.append(travel * 1e6)
            if (touched if oracle else reading.contact) and not run.fired:
                run.fired, run.false_contact = True, not touched
                if stop_on_contact:
                    return True
        return touched and (travel > SAFETY_TRAVEL_M or run.punctured)

    here = h.robot.kinematics(h.last.q).tip_m  # lower straight down from where the tip is
    line = PathConstraint.line(here, np.array([0.0, 0.0, 1.0]))
    floor = here - np.array([0.0, 0.0, approach_m + 0.2e-3])
    last, _ = move_tip(h, floor, speed_m_s=speed_m_s, path=line, on_step=on_step,
                       max_steps=int((approach_m + 0.2e-3) / speed_m_s * 60) + 60)
    last = hold(h, STOP_HOLD_STEPS)
    metrics = last.truth.get("metrics", {})
    run.duration_s = last.state.stamp_s - started_s
    run.punctured = run.punctured or metrics.get("first_puncture_s") is not None
    if metrics.get("first_contact_s") is not None:
        run.overshoot_um = float(metrics.get("z_travel_after_contact_m", 0.0)) * 1e6
    if not run.fired:
        run.missed = True
    elif run.punctured and not run.false_contact:
        run.note = "punctured before the robot stopped"
    return run


def lowering_runs(runs: int, seed: int, settings: NccSettings, connect: tuple[str, ...] = (),
                  speed_m_s: float = LOWER_SPEED_M_S, stop_on_contact: bool = True,
                  oracle: bool = False) -> list[LoweringRun]:
    """`runs` lowerings on eyes seed, seed+1, … in one simulator process (blocks; ~1 s wall each)."""
    out: list[LoweringRun] = []
    h: SimHarness | None = None
    try:
        for i in range(runs):
            try:
                if h is None:
                    h = SimHarness(seed + i, connect=connect)
                elif i:
                    h.reset(seed + i)
                out.append(run_lowering(h, settings, speed_m_s, stop_on_contact=stop_on_contact, oracle=oracle))
            except DeviceError as exc:  # a stalled device: record it, start afresh for the next eye
                _log.warning("lowering_device_error", seed=seed + i, error=str(exc))
                out.append(LoweringRun(seed=seed + i, device_error=True, note=f"device error: {exc}"))
                if h is not None:
                    h.close()
                    h = None
    finally:
        if h is not None:
            h.close()
    return out


def evaluate_contact(runs: int, seed: int, settings: NccSettings | None = None, connect: tuple[str, ...] = (),
                     speed_m_s: float = LOWER_SPEED_M_S, oracle: bool = False) -> dict[str, Any]:
    """The `eval contact` JSON summary: runs, overshoot_um (statistic), false_contacts, missed, …

    `oracle=True` replaces the detector by the truth (the latency floor; see `run_lowering`).
    """
    settings = settings or NccSettings()
    started = time.perf_counter()
    results = lowering_runs(runs, seed, settings, connect, speed_m_s, oracle=oracle)
    detected = [r for r in results if r.fired and not r.false_contact]
    return {
        "runs": runs, "seed": seed, "gamma": settings.gamma, "speed_mm_s": speed_m_s * 1e3, "oracle": oracle,
        "overshoot_um": summarize(r.overshoot_um for r in detected),
        "false_contacts": sum(r.false_contact for r in results),
        "missed": sum(r.missed for r in results),
        "device_errors": sum(r.device_error for r in results),
        "punctured": sum(r.punctured for r in results),
        "duration_s": summarize(r.duration_s for r in results),
        "ncc_ms": summarize(ms for r in results for ms in r.ncc_ms),
        "per_run": [{k: v for k, v in asdict(r).items() if k not in ("drops", "in_contact", "travel_um", "ncc_ms")}
                    for r in results],
        "wall_s": time.perf_counter() - started,
    }
