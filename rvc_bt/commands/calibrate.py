"""`rvc-bt calibrate`: fit the camera–robot map by moving the needle through a grid at working height.

Starts the simulator (a child process, lockstep) unless `--connect EP` (or `--zenoh-config F`, with
`--ns` like every networked command) names a running lockstep device,
learns the robot description and camera info from their queryables, runs `CalibrationRoutine` (MPC on the
plane Z = working height, tip tracked in each frame) and writes the calibration JSON to `--out`. It talks
to the device as the executive does (`DeviceLink`: robot state, frames, commands; never the simulator's
truth), so a real robot bridge and camera calibrate the same way. Exit 0 when the residual is within
`--max-residual-px` (0.5 px), 1 when it is not or the routine failed. With `--check F` it only loads F
against the camera's info (exit 2 with the reason if F is stale or mismatched).
"""

from __future__ import annotations

import argparse
import subprocess
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from rvc_bt.commands._arg_checks import int_at_least, writable_file
from rvc_bt.control.mpc import MpcSettings, RcmMpc
from rvc_bt.devices.embedded_sim import free_loopback_endpoint, start_simulator, stop_simulator
from rvc_bt.errors import DeviceError, UsageError
from rvc_bt.executive.device_link import DeviceLink
from rvc_bt.executive.robot_link import RobotLink
from rvc_bt.model.robot_model import RobotModel
from rvc_bt.perception.calibration import CameraRobotCalibration
from rvc_bt.perception.calibration_routine import CalibrationRoutine, CalibrationSettings
from rvc_bt.skills.calibrate import CalibrateParams
from rvc_bt.summary_file import write_summary
from rvc_bt.transport.codec import CameraInfo
from rvc_bt.transport.frame_timing import frame_due
from rvc_bt.transport.session import TransportConfig, add_transport_arguments
from rvc_bt.tree.messages import bound_phrase

NAME = "calibrate"
HELP = "calibrate the camera-robot map (grid at working height, tip tracking, affine fit) and save it"
MAX_STEPS = 20000
STATE_TIMEOUT_S = 10.0
# The command-line flags and the Calibrate skill's parameters they set (one set of bounds for both).
_FLAG_OF_PARAM = {"working_height_mm": "--working-height-mm", "half_extent_mm": "--extent-mm", "grid": "--grid",
                  "max_residual_px": "--max-residual-px"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=Path("calibration.json"), help="calibration file to write")
    parser.add_argument("--check", type=Path, default=None, metavar="F",
                        help="only check that F fits the camera (size, px/mm); write nothing")
    parser.add_argument("--seed", type=int, default=0, help="eye seed of the embedded simulator")
    parser.add_argument("--working-height-mm", type=float, default=0.3,
                        help="tip height of the grid (mm, 0.15..3)")
    parser.add_argument("--extent-mm", type=float, default=0.8, help="grid half extent (mm, above 0.05, at most 2)")
    parser.add_argument("--grid", type=int, default=3, help="grid points per side (2..7)")
    parser.add_argument("--max-residual-px", type=float, default=0.5,
                        help="residual above this fails (exit 1; above 0, at most 10)")
    parser.add_argument("--json", type=Path, help="write a summary as JSON to this file")
    # --connect EP (or --zenoh-config F): a running lockstep device instead of the embedded simulator
    add_transport_arguments(parser)


def calibration_params(args: argparse.Namespace) -> CalibrateParams:
    """The flags as the Calibrate skill's parameters, with its bounds; UsageError naming the flag otherwise."""
    values = {"working_height_mm": args.working_height_mm, "half_extent_mm": args.extent_mm, "grid": args.grid,
              "max_residual_px": args.max_residual_px}
    try:
        return CalibrateParams(**values)
    except ValidationError as exc:
        problems = []
        for err in exc.errors():
            name = str(err["loc"][0]) if err["loc"] else ""
            words = bound_phrase(err) or str(err.get("msg", err["type"]))
            problems.append(f"{_FLAG_OF_PARAM.get(name, name)} {values.get(name)!r}: {words}")
        raise UsageError("; ".join(problems)) from None


def calibrate_over(link: DeviceLink, robot: RobotModel, camera: CameraInfo,
                   settings: CalibrationSettings) -> CalibrationRoutine:
    """Run the routine against a lockstep device until it finishes (blocks); returns the finished routine.

    Each tick takes the device's next state and, when one is due at its stamp (the camera's frame rate),
    that step's frame; the command goes out with the state's seq, resent while the device does not advance.
    """
    routine = CalibrationRoutine(RcmMpc(robot, MpcSettings()), camera.width, camera.height, camera.px_per_mm,
                                 settings)
    commands = RobotLink(link.commands, robot.nq, sender="rvc-bt calibrate")
    state = link.wait_state(-1, STATE_TIMEOUT_S)
    seen = -1
    for _ in range(MAX_STEPS):
        image = None
        frame = (link.wait_frame(state.stamp_s, STATE_TIMEOUT_S) if frame_due(state.stamp_s, camera.frame_rate_hz)
                 else link.frames.latest())
        if frame is not None and frame.seq != seen:
            seen, image = frame.seq, frame.image
        dq = routine.tick(np.asarray(state.q), np.asarray(state.dq), image)
        commands.begin_tick(state)
        if routine.finished:
            commands.stop("calibration finished")
            commands.flush()
            return routine
        commands.command(np.asarray(dq, dtype=float), reason="calibration")
        commands.flush()
        state = link.wait_state(state.seq, STATE_TIMEOUT_S, resend=commands.resend)
    raise DeviceError(f"calibration did not finish within {MAX_STEPS} control steps")


def run(args: argparse.Namespace) -> int:
    params = calibration_params(args)
    int_at_least("--seed", args.seed, 0)
    if args.check is None:  # checked before the robot moves: a bad path would lose the calibration after it
        writable_file("--out", args.out)
    if args.json:
        writable_file("--json", args.json)
    transport = TransportConfig.from_args(args)  # a bad --ns or endpoint fails here, before anything starts
    proc: subprocess.Popen[str] | None = None
    if not (transport.connect or transport.config_file):
        endpoint = free_loopback_endpoint()
        proc = start_simulator(["--seed", str(args.seed), "--listen", endpoint, "--ns", transport.ns])
        transport = TransportConfig(connect=(endpoint,), listen=transport.listen, ns=transport.ns)
    link: DeviceLink | None = None
    try:
        link = DeviceLink(transport)
        info = link.fetch_info(STATE_TIMEOUT_S)
        camera = info.camera
        if args.check is not None:
            cal = CameraRobotCalibration.load(args.check, camera.width, camera.height, camera.px_per_mm)
            print(f"{args.check}: fits the {camera.width}x{camera.height} camera at {camera.px_per_mm} px/mm "
                  f"(residual {cal.residual_px:.3f} px when made)")
            return 0
        settings = CalibrationSettings(working_height_m=params.working_height_mm * 1e-3,
                                       half_extent_m=params.half_extent_mm * 1e-3, grid=params.grid)
        routine = calibrate_over(link, RobotModel(info.description), camera, settings)
    finally:
        if link is not None:
            link.close()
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
        write_summary("--json", args.json, summary)
    return 0 if routine.result is not None and routine.result.residual_px <= params.max_residual_px else 1
