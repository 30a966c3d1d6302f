"""`eval puncture`: simulated insertions in closed loop, stopped by the puncture CNN; overshoot from truth.

Each run (a new eye per seed, in one simulator process over Zenoh) first lowers onto a vein and stops on
the NCC contact detector (`contact_eval.run_lowering`; truth is not used to stop). It then inserts along
the needle-tip axis with the MPC's line constraint at `speed_m_s`, tracks the tip in every frame
(`TipTracker`, prior from the kinematics through the prior calibration), feeds the crop around the
TRACKED tip to `PunctureDetector`, and stops the robot on the frame the detector confirms puncture.
Truth then gives the extra Z travel of the nominal tip after the true puncture (`overshoot_um`), a
detection before the true puncture (`false_punctures`), none before the safety cap (`missed`), and
double punctures. Runs whose lowering did not end in a clean vein contact (or whose simulator stalled,
`device_errors`) are counted under `skipped`. `ok` says whether issue 5's targets hold (overshoot median
≤ 10 µm and max ≤ 20 µm, false punctures ≤ 1 %, no miss, no double puncture); `rvc-bt eval puncture`
exits 1 when it is False.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from rvc_bt.control.path_constraint import PathConstraint
from rvc_bt.errors import DeviceError
from rvc_bt.evaluation.contact_eval import run_lowering
from rvc_bt.evaluation.harness import SimHarness, Step
from rvc_bt.evaluation.moves import hold, move_tip
from rvc_bt.log import get_logger
from rvc_bt.perception.calibration import CameraRobotCalibration
from rvc_bt.perception.contact_ncc import NccSettings
from rvc_bt.perception.tip_tracker import TipPrior, TipTracker
from rvc_bt.puncture.detector import ConfirmationRule, PunctureDetector
from rvc_bt.stats import summarize

INSERT_SPEED_M_S = 0.2e-3  # along the tip axis (≈ 0.085 mm/s in Z at 25°): ~2.8 µm of Z per frame
MAX_INSERTION_M = 0.4e-3  # the strongest walls (12 mN) need ~0.2 mm of axial travel
SAFETY_TRAVEL_M = 60e-6  # evaluation stops this far (Z) past the true puncture and counts a miss
STOP_HOLD_STEPS = 12
# Targets of issue 5 on unseen seeds: overshoot median / max, false punctures as a fraction of runs.
TARGET_MEDIAN_UM, TARGET_MAX_UM, TARGET_FALSE_FRACTION = 10.0, 20.0, 0.01
_log = get_logger("rvc_bt.evaluation.puncture_eval")


@dataclass
class InsertionRun:
    """One insertion's outcome (truth-side) and the detector's cost."""

    seed: int
    skipped: str = ""
    device_error: bool = False  # the run broke off (device stalled); neither missed nor false
    detected: bool = False
    punctured: bool = False
    false_puncture: bool = False
    missed: bool = False
    double_puncture: bool = False
    overshoot_um: float = math.nan
    detect_delay_frames: int | None = None
    puncture_force_mn: float = math.nan
    max_probability_before: float = 0.0
    inference_ms_max: float = 0.0
    trace: list[tuple[float, float, float, float, float, str]] = field(default_factory=list)  # per frame:
    # (p, tracked u, tracked v, true u, true v, needle state) — for diagnosis, not in the JSON summary


def run_insertion(h: SimHarness, detector: PunctureDetector, speed_m_s: float = INSERT_SPEED_M_S) -> InsertionRun:
    """Lower to contact (NCC), insert until the detector fires; blocks a few seconds."""
    run = InsertionRun(seed=h.seed)
    lowering = run_lowering(h, NccSettings(), stop_on_contact=True)
    if not lowering.fired or lowering.false_contact or lowering.punctured:
        run.skipped = f"lowering: fired={lowering.fired} false={lowering.false_contact} " \
                      f"punctured={lowering.punctured} {lowering.note}".strip()
        return run
    cam = h.camera
    cal = CameraRobotCalibration.prior(cam.width, cam.height, cam.px_per_mm)
    kin = h.robot.kinematics(h.last.q)
    start, axis = kin.tip_m.copy(), kin.tip_axis.copy()
    tracker = TipTracker()
    detector.reset()
    frames_after = -1
    fired_frame: int | None = None
    frame_count = 0

    def on_step(s: Step) -> bool:
        nonlocal frames_after, fired_frame, frame_count
        metrics = s.truth.get("metrics", {})
        punctured = metrics.get("first_puncture_s") is not None
        if punctured and frames_after < 0:
            frames_after = 0
            run.punctured = True
            events = [e for e in s.truth.get("events", []) if e["type"] == "puncture"]
            if events:
                run.puncture_force_mn = float(events[0]["force_n"]) * 1e3
        if s.frame is not None:
            frame_count += 1
            if punctured:
                frames_after += 1
            k = h.robot.kinematics(s.q)
            est = tracker.update(s.frame.image, TipPrior(tuple(cal.project(k.tip_m)),
                                                         cal.direction(k.tip_axis)))
            uv = est.uv_px if est.uv_px is not None else tuple(cal.project(k.tip_m))
            reading = detector.update(s.frame.image, uv)
            run.inference_ms_max = max(run.inference_ms_max, reading.inference_ms)
            true_uv = s.truth.get("tip_px", (math.nan, math.nan))
            run.trace.append((reading.probability, float(uv[0]), float(uv[1]), float(true_uv[0]),
                              float(true_uv[1]), str(s.truth.get("needle_state", ""))))
            if not punctured:
                run.max_probability_before = max(run.max_probability_before, reading.probability)
            if reading.detected:
                run.detected = True
                run.false_puncture = not punctured
                # frames after the first one that shows the puncture (0: on it), as training's held-out
                # evaluation counts from the first positive frame; -1 would be a false puncture (None then)
                fired_frame = frames_after - 1 if punctured else None
                return True
        if s.truth.get("metrics", {}).get("counts", {}).get("double_puncture", 0):
            return True
        return punctured and float(metrics.get("z_travel_after_puncture_m", 0.0)) > SAFETY_TRAVEL_M

    line = PathConstraint.line(start, axis)
    move_tip(h, start + axis * MAX_INSERTION_M, speed_m_s=speed_m_s, path=line, on_step=on_step,
             max_steps=int(MAX_INSERTION_M / speed_m_s * 60) + 60)
    last = hold(h, STOP_HOLD_STEPS)
    metrics = last.truth.get("metrics", {})
    run.punctured = run.punctured or metrics.get("first_puncture_s") is not None
    run.double_puncture = int(metrics.get("counts", {}).get("double_puncture", 0)) > 0
    if run.punctured:
        run.overshoot_um = float(metrics.get("z_travel_after_puncture_m", 0.0)) * 1e6
    run.missed = run.punctured and not run.detected
    if run.detected and not run.false_puncture:
        run.detect_delay_frames = fired_frame
    return run


def evaluate_puncture(runs: int, seed: int, weights: Path | None = None, rule: ConfirmationRule | None = None,
                      speed_m_s: float = INSERT_SPEED_M_S, connect: tuple[str, ...] = ()) -> dict[str, Any]:
    """The `eval puncture` JSON summary: runs, overshoot_um (statistic), false_punctures, missed, double_punctures.

    Eyes are seeds `seed`, `seed`+1, … (training eyes are ≥ 1_000_000, so small seeds are unseen).
    Blocks: a few seconds of wall time per run.
    """
    detector = PunctureDetector(weights, rule=rule)
    started = time.perf_counter()
    results: list[InsertionRun] = []
    h: SimHarness | None = None
    try:
        for i in range(runs):
            try:
                if h is None:
                    h = SimHarness(seed + i, connect=connect)
                elif i:
                    h.reset(seed + i)
                results.append(run_insertion(h, detector, speed_m_s))
            except DeviceError as exc:  # a stalled device: record it, start afresh for the next eye
                _log.warning("insertion_device_error", seed=seed + i, error=str(exc))
                results.append(InsertionRun(seed=seed + i, device_error=True, skipped=f"device error: {exc}"))
                if h is not None:
                    h.close()
                    h = None
    finally:
        if h is not None:
            h.close()
    done = [r for r in results if not r.skipped]
    overshoot = summarize(r.overshoot_um for r in done if r.detected and not r.false_puncture)
    false_punctures = sum(r.false_puncture for r in done)
    double_punctures = sum(r.double_puncture for r in done)
    median, worst = overshoot["median"], overshoot["max"]
    ok = (median is not None and worst is not None and median <= TARGET_MEDIAN_UM and worst <= TARGET_MAX_UM
          and false_punctures <= TARGET_FALSE_FRACTION * max(len(done), 1) and double_punctures == 0
          and sum(r.missed for r in done) == 0)
    return {
        "runs": runs, "seed": seed, "speed_mm_s": speed_m_s * 1e3, "ok": ok,
        "threshold": detector.rule.threshold, "confirm_frames": detector.rule.confirm_frames,
        "overshoot_um": overshoot,
        "false_punctures": false_punctures,
        "missed": sum(r.missed for r in done),
        "double_punctures": double_punctures,
        "skipped": len(results) - len(done),
        "device_errors": sum(r.device_error for r in results),
        "not_punctured": sum(not r.punctured and not r.detected for r in done),
        "detect_delay_frames": summarize(float(r.detect_delay_frames) for r in done
                                         if r.detect_delay_frames is not None),
        "inference_ms_max": max((r.inference_ms_max for r in done), default=0.0),
        "per_run": [{k: v for k, v in asdict(r).items() if k != "trace"} for r in results],
        "wall_s": time.perf_counter() - started,
    }
