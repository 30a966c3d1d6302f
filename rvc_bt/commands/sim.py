"""`rvc-bt sim`: run the simulated rig (eye, robot, microscope) as a device process on Zenoh.

The executive never imports `sim`, so this command validates its flags and then replaces itself with
`python -m sim` (the same flags); `python -m sim` parses them with `add_arguments` below.
"""

from __future__ import annotations

import argparse
import os
import sys

from rvc_bt.commands._arg_checks import int_at_least
from rvc_bt.errors import UsageError
from rvc_bt.transport.session import add_transport_arguments, ns_flag

NAME = "sim"
HELP = "run the simulated eye, robot and microscope on Zenoh (lockstep by default)"
DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def parse_motion(text: str) -> tuple[float, float]:
    """`AMPLITUDE_UM,FREQ_HZ` → (amplitude in metres, frequency in Hz); UsageError naming the flag."""
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        amplitude_um, freq_hz = float(parts[0]), float(parts[1])
    except ValueError:
        raise UsageError(f"--motion {text!r}: expected AMPLITUDE_UM,FREQ_HZ, e.g. 50,0.3") from None
    if not (0.0 <= amplitude_um <= 1000.0) or not (0.0 <= freq_hz <= 10.0):
        raise UsageError(f"--motion {text!r}: expected amplitude 0..1000 µm and frequency 0..10 Hz")
    return amplitude_um * 1e-6, freq_hz


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seed", type=int, default=0, help="eye seed (veins, appearance, tissue)")
    parser.add_argument("--realtime", action="store_true",
                        help="wall-clock 60 Hz loop instead of lockstep (one step per command)")
    parser.add_argument("--motion", default=None, metavar="AMPLITUDE_UM,FREQ_HZ",
                        help="breathing-like eye motion, e.g. 50,0.3 (off by default)")
    parser.add_argument("--no-render", action="store_true", help="physics only: publish no frames")
    parser.add_argument("--exit-with-parent", action="store_true",
                        help="stop when the process that started this one exits (embedded simulators)")
    add_transport_arguments(parser)


def sim_argv(args: argparse.Namespace) -> list[str]:
    """The `python -m sim` arguments equivalent to parsed `rvc-bt sim` flags."""
    argv = ["--seed", str(args.seed), "--ns", args.ns]
    for flag, name in (("--log-format", "log_format"), ("--log-level", "log_level")):
        if getattr(args, name, None):  # rvc-bt's global flags travel to the child
            argv += [flag, getattr(args, name)]
    if args.realtime:
        argv.append("--realtime")
    if args.motion:
        argv += ["--motion", args.motion]
    if args.no_render:
        argv.append("--no-render")
    if args.exit_with_parent:
        argv.append("--exit-with-parent")
    if args.zenoh_config:
        argv += ["--zenoh-config", str(args.zenoh_config)]
    for ep in args.listen:
        argv += ["--listen", ep]
    for ep in args.connect:
        argv += ["--connect", ep]
    return argv


def check_flags(args: argparse.Namespace) -> None:
    """Refuse bad flag values with a UsageError naming the flag, before a simulator starts."""
    int_at_least("--seed", args.seed, 0)  # the eye generator takes non-negative seeds only
    if args.motion:
        parse_motion(args.motion)
    ns_flag(args)


def run(args: argparse.Namespace) -> int:
    check_flags(args)  # fail here, with exit code 2, before starting anything
    argv = [sys.executable, "-m", "sim", *sim_argv(args)]
    sys.stdout.flush()
    sys.stderr.flush()
    os.execv(sys.executable, argv)  # never returns: signals now reach the simulator directly
    return 1  # pragma: no cover
