"""`python -m sim ...`: the simulator device process (the same flags as `rvc-bt sim`)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from rvc_bt.cli import take_negative_values
from rvc_bt.commands.sim import DEFAULT_LISTEN, HELP, add_arguments, check_flags, parse_motion
from rvc_bt.errors import RvcError, UsageError
from rvc_bt.log import configure_logging
from rvc_bt.opencv_threads import limit_opencv_threads
from rvc_bt.transport.session import TransportConfig


def main(argv: Sequence[str] | None = None) -> int:
    """Parse flags, run the device until SIGINT/SIGTERM; exit 0 clean, 2 bad input, 1 device failure."""
    parser = argparse.ArgumentParser(prog="python -m sim", description=HELP)
    take_negative_values(parser)
    parser.add_argument("--log-format", choices=("auto", "console", "json"), default="auto")
    parser.add_argument("--log-level", choices=("debug", "info", "warning", "error"), default="info")
    add_arguments(parser)
    args = parser.parse_args(argv)
    configure_logging(args.log_format, args.log_level)
    limit_opencv_threads()  # the renderer's many small OpenCV calls: a pool only spins
    try:
        from sim.motion import EyeMotion
        from sim.server import SimConfig, serve_forever

        check_flags(args)
        amplitude_m, freq_hz = parse_motion(args.motion) if args.motion else (0.0, 0.0)
        transport = TransportConfig.from_args(args)
        if not transport.listen and not transport.connect and transport.config_file is None:
            transport = TransportConfig(listen=(DEFAULT_LISTEN,), ns=transport.ns)
        config = SimConfig(seed=args.seed, realtime=args.realtime, render=not args.no_render,
                           motion=EyeMotion(amplitude_m, freq_hz), transport=transport)
        return serve_forever(config, exit_with_parent=args.exit_with_parent)
    except UsageError as exc:
        sys.stderr.write(f"python -m sim: error: {exc}\n")
        return 2
    except RvcError as exc:
        sys.stderr.write(f"python -m sim: {exc}\n")
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
