"""`python -m drivers camera|replay ...`: run a camera driver as its own process until SIGINT/SIGTERM.

Prints one JSON line `{"event": "ready", ...}` on stdout once the session is open; logs go to stderr.
Exit codes as rvc-bt's: 0 done, 1 device failure, 2 bad usage.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

from drivers.camera_opencv import (
    Backoff,
    CameraPublisher,
    OpenCVCamera,
    OpenCVCameraConfig,
    load_px_per_mm,
    parse_source,
)
from drivers.replay_video import VideoReplay, VideoReplayConfig
from rvc_bt.errors import RvcError, UsageError
from rvc_bt.log import configure_logging
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, add_transport_arguments, open_session

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        self.print_usage(sys.stderr)
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_USAGE)


def build_parser() -> argparse.ArgumentParser:
    """Parser with the `camera` and `replay` subcommands and the shared transport flags."""
    parser = _Parser(prog="python -m drivers", description="rvc-bt camera drivers over Zenoh")
    parser.add_argument("--log-format", choices=("auto", "console", "json"), default="auto")
    parser.add_argument("--log-level", choices=("debug", "info", "warning", "error"), default="info")
    sub = parser.add_subparsers(dest="driver", metavar="DRIVER", parser_class=_Parser)

    cam = sub.add_parser("camera", help="publish an OpenCV camera (index, file or GStreamer pipeline)")
    cam.add_argument("--source", required=True, help="device index (0), video file, or GStreamer pipeline")
    cam.add_argument("--px-per-mm", type=float, help="image scale prior (px/mm)")
    cam.add_argument("--calibration", type=Path, help='JSON file {"px_per_mm": ...} instead of --px-per-mm')
    cam.add_argument("--fps", type=float, help="request this frame rate from the device (read back)")
    cam.add_argument("--width", type=int, help="request this width from the device (read back)")
    cam.add_argument("--height", type=int, help="request this height from the device (read back)")
    cam.add_argument("--max-rate-hz", type=float,
                     help="cap the publish rate (a video file: publish at this rate instead of its own)")
    cam.add_argument("--loop", action="store_true",
                     help="a video file: start it again at its end (default: stop there, exit 0)")
    cam.add_argument("--reconnect-max-s", type=float, default=2.0, help="longest back-off between retries")
    cam.add_argument("--reconnect-attempts", type=int, help="give up after N failed retries (default never)")

    rep = sub.add_parser("replay", help="republish a video file with its own timing")
    rep.add_argument("file", type=Path, help="video file")
    rep.add_argument("--px-per-mm", type=float, help="image scale prior (px/mm)")
    rep.add_argument("--calibration", type=Path, help='JSON file {"px_per_mm": ...} instead of --px-per-mm')
    rep.add_argument("--loop", action="store_true", help="start again at the end")
    rep.add_argument("--fps", type=float, help="override the file's frame rate")
    rep.add_argument("--speed", type=float, default=1.0, help="time scale (2.0 = twice as fast)")
    rep.add_argument("--wait-subscriber-s", type=float, default=0.0,
                     help="hold the first frame until a subscriber appears, at most this long")

    for p in (cam, rep):
        p.add_argument("--encoding", choices=("bgr8", "mono8"), default="bgr8")
        p.add_argument("--jpeg-quality", type=int, help="send JPEG at this quality (1..100) instead of raw")
        add_transport_arguments(p)
    return parser


def _check_flags(args: argparse.Namespace) -> None:
    """Refuse flag values the drivers would take wrongly (NaN as "no limit", 0 as quality) before a session
    opens; the device configs check the rest (px/mm, fps, size, speed)."""
    if args.jpeg_quality is not None and not 1 <= args.jpeg_quality <= 100:
        raise UsageError(f"--jpeg-quality {args.jpeg_quality}: expected an integer in 1..100")
    positive = [("--max-rate-hz", getattr(args, "max_rate_hz", None)),
                ("--reconnect-max-s", getattr(args, "reconnect_max_s", None))]
    for flag, value in positive:
        if value is not None and not (math.isfinite(value) and value > 0):
            raise UsageError(f"{flag} {value}: expected a finite number above 0")
    wait_s = getattr(args, "wait_subscriber_s", None)
    if wait_s is not None and not (math.isfinite(wait_s) and wait_s >= 0):
        raise UsageError(f"--wait-subscriber-s {wait_s}: expected a finite number of seconds >= 0")
    attempts = getattr(args, "reconnect_attempts", None)
    if attempts is not None and attempts < 0:
        raise UsageError(f"--reconnect-attempts {attempts}: expected an integer >= 0")


def _run(args: argparse.Namespace, stop: threading.Event) -> int:
    _check_flags(args)
    px_per_mm = load_px_per_mm(args.px_per_mm, args.calibration)
    transport = TransportConfig.from_args(args)
    keys = Keys(transport.ns)
    if args.driver == "camera":
        camera = OpenCVCamera(OpenCVCameraConfig(source=parse_source(args.source), px_per_mm=px_per_mm,
                                                 fps=args.fps, width=args.width, height=args.height,
                                                 encoding=args.encoding))
        backoff = Backoff(max_s=args.reconnect_max_s, max_attempts=args.reconnect_attempts)
        session = open_session(transport)
        try:
            publisher = CameraPublisher(session, keys, camera, jpeg_quality=args.jpeg_quality,
                                        backoff=backoff, max_rate_hz=args.max_rate_hz, loop=args.loop)
            publisher.run(stop, on_ready=lambda: _ready("camera", keys))  # ready once the source is open
        finally:
            session.close()
        return EXIT_OK
    config = VideoReplayConfig(path=args.file, px_per_mm=px_per_mm, loop=args.loop, fps=args.fps,
                               speed=args.speed, encoding=args.encoding, jpeg_quality=args.jpeg_quality,
                               wait_for_subscriber_s=args.wait_subscriber_s)
    session = open_session(transport)
    try:
        replay = VideoReplay(session, keys, config)
        _ready("replay", keys, fps=replay.fps)
        replay.run(stop)
    finally:
        session.close()
    return EXIT_OK


def _ready(driver: str, keys: Keys, **extra: object) -> None:
    print(json.dumps({"event": "ready", "driver": driver, "frame_key": keys.frame, **extra}), flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    """Parse, install SIGINT/SIGTERM → clean stop, run the driver; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.driver is None:
        parser.print_help()
        return EXIT_USAGE
    configure_logging(args.log_format, args.log_level)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        return _run(args, stop)
    except UsageError as exc:
        sys.stderr.write(f"drivers {args.driver}: error: {exc}\n")
        return EXIT_USAGE
    except RvcError as exc:
        sys.stderr.write(f"drivers {args.driver}: {exc}\n")
        return EXIT_FAILED


if __name__ == "__main__":
    raise SystemExit(main())
