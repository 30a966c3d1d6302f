"""`rvc-bt calibrate`: fit the camera–robot map by moving the needle through a grid at working height.

Starts the simulator (a child process, lockstep) unless `--connect EP` names a running lockstep device,
learns the robot description and camera info from their queryables, runs `CalibrationRoutine` (MPC on the
plane Z = working height, tip tracked in each frame) and writes the calibration JSON to `--out`. Exit 0
when the residual is within `--max-residual-px` (0.5 px), 1 when it is not or the routine failed. With
`--check F` it only loads F against the camera's info (exit 2 with the reason if F is stale or mismatched).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
from pathlib import Path

import numpy as np

from rvc_bt.bench.sim_bench import SimClient, free_loopback_endpoint, start_simulator, stop_simulator
from rvc_bt.control.mpc import MpcSettings, RcmMpc
from rvc_bt.errors import DeviceError, UsageError
from rvc_bt.model.description import RobotDescription
from rvc_bt.model.robot_model import RobotModel
from rvc_bt.perception.calibration import CameraRobotCalibration
from rvc_bt.perception.calibration_routine import CalibrationRoutine, CalibrationSettings
from rvc_bt.transport.bus import query
from rvc_bt.transport.codec import CameraInfo

NAME = "calibrate"
HELP = "calibrate the camera-robot map (grid at working height, tip tracking, affine fit) and save it"
MAX_STEPS = 20000


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("calibration.json"), help="calibration file to write")
    parser.add_argument("--check", type=Path, default=None, metavar="F",
                        help="only check that F fits the camera (size, px/mm); write nothing")
    parser.add_argument("--seed", type=int, default=0, help="eye seed of the embedded simulator")
    parser.add_argument("--connect", action="append", default=[], metavar="EP",
                        help="a running lockstep device (Zenoh endpoint) instead of the embedded simulator")
    parser.add_argument("--working-height-mm", type=float, default=0.3, help="tip height of the grid (mm)")
    parser.add_argument("--extent-mm", type=float, default=0.8, help="grid half extent (mm)")
    parser.add_argument("--grid", type=int, default=3, help="grid points per side")
    parser.add_argument("--max-residual-px", type=float, default=0.5, help="residual above this fails (exit 1)")
    parser.add_argument("--json", type=Path, help="write a summary as JSON to this file")


def calibrate_over(client: SimClient, robot: RobotModel, camera: CameraInfo,
                   settings: CalibrationSettings) -> CalibrationRoutine:
    """Run the routine on a lockstep client until it finishes (blocks); returns the finished routine."""
    routine = CalibrationRoutine(RcmMpc(robot, MpcSettings()), camera.width, camera.height, camera.px_per_mm,
                                 settings)
    seen = -1
    for _ in range(MAX_STEPS):
        state = client.states.latest() or client.wait_ready()
        frame = client.frame_for(state)  # the step's own frame: it follows its state on the wire
        image = None
        if frame is not None and frame.seq != seen:
            seen, image = frame.seq, frame.image
        dq = routine.tick(np.asarray(state.q), np.asarray(state.dq), image)
        if routine.finished:
            client.step([0.0] * robot.nq)
            return routine
        client.step([float(v) for v in dq])
    raise DeviceError(f"calibration did not finish within {MAX_STEPS} control steps")


def run(args: argparse.Namespace) -> int:
    if args.grid < 2 or not (args.extent_mm > 0 and math.isfinite(args.working_height_mm)):
        raise UsageError(f"--grid {args.grid} / --extent-mm {args.extent_mm}: expected grid >= 2 and extent > 0")
    proc: subprocess.Popen[str] | None = None
    endpoints = list(args.connect)
    if not endpoints:
        endpoints = [free_loopback_endpoint()]
        proc = start_simulator(["--seed", str(args.seed), "--listen", endpoints[0]])
    client: SimClient | None = None
    try:
        client = SimClient(endpoints, digest_frames=False)
        client.wait_ready()
        camera = query(client.session, client.keys.camera_info, CameraInfo, 10.0)
        if args.check is not None:
            cal = CameraRobotCalibration.load(args.check, camera.width, camera.height, camera.px_per_mm)
            print(f"{args.check}: fits the {camera.width}x{camera.height} camera at {camera.px_per_mm} px/mm "
                  f"(residual {cal.residual_px:.3f} px when made)")
            return 0
        description = query(client.session, client.keys.robot_description, RobotDescription, 10.0)
        settings = CalibrationSettings(working_height_m=args.working_height_mm * 1e-3,
                                       half_extent_m=args.extent_mm * 1e-3, grid=args.grid)
        routine = calibrate_over(client, RobotModel(description), camera, settings)
    finally:
        if client is not None:
            client.close()
        if proc is not None:
            stop_simulator(proc)
    summary = {"ok": not routine.failed, "message": routine.progress.message,
               "points": len(routine.progress.xy_m), "skipped": routine.progress.skipped}
    if routine.result is not None:
        routine.result.save(args.out)
        summary.update(out=str(args.out), residual_px=routine.result.residual_px,
                       max_residual_px=routine.result.max_residual_px, matrix=routine.result.matrix)
        print(f"calibration: {routine.progress.message}; written to {args.out}")
    else:
        print(f"calibration failed: {routine.progress.message}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2) + "\n")
    return 0 if routine.result is not None and routine.result.residual_px <= args.max_residual_px else 1
