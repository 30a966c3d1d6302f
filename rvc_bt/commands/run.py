"""`rvc-bt run TREE`: run a procedure tree against the embedded simulator (default) or networked devices."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from rvc_bt.commands._arg_checks import int_at_least, positive_finite, writable_file
from rvc_bt.commands.sim import parse_motion
from rvc_bt.commands.validate import add_set_argument
from rvc_bt.errors import UsageError
from rvc_bt.evaluation.trial_summary import trial_summary
from rvc_bt.executive import interrupt
from rvc_bt.summary_file import write_summary
from rvc_bt.transport.session import TransportConfig, add_transport_arguments

NAME = "run"
HELP = "run a procedure tree (embedded simulator by default)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("tree", type=Path, help="tree file (YAML)")
    parser.add_argument("--seed", type=int, default=0, help="simulator seed (eye, veins, noise)")
    parser.add_argument("--goal", help="goal pixel X,Y, or `console` to wait for a click in the web console; "
                                       "default: a vein near the tip, found in the first frame")
    parser.add_argument("--allow-off-vein", action="store_true",
                        help="accept a --goal that is not on a vein (refused by default, before anything moves)")
    parser.add_argument("--realtime", action="store_true", help="wall-clock time instead of lockstep")
    add_set_argument(parser)
    parser.add_argument("--calibration", type=Path, help="camera-robot calibration file (rvc-bt calibrate)")
    parser.add_argument("--weights", type=Path, help="puncture CNN weights (default: the shipped ones)")
    parser.add_argument("--motion", help="embedded simulator only: eye motion AMPLITUDE_UM,FREQ_HZ")
    parser.add_argument("--max-duration", type=float, default=60.0, help="time budget in seconds (default 60)")
    parser.add_argument("--json", type=Path, help="write the run summary as JSON to this file")
    recording = parser.add_mutually_exclusive_group()  # both at once: which one did the user mean?
    recording.add_argument("--record", type=Path, metavar="F",
                           help="record the trial to this MCAP file (default: recordings/TREE_seedN_TIME.mcap)")
    recording.add_argument("--no-record", action="store_true", help="do not record the trial")
    parser.add_argument("--console", type=int, nargs="?", const=8080, metavar="PORT",
                        help="also serve the web console on 127.0.0.1:PORT (default 8080) for this trial")
    add_transport_arguments(parser)


def _fmt(value: Any, unit: str) -> str:
    return "—" if value is None else f"{value:.1f} {unit}"


def _check_flags(args: argparse.Namespace) -> None:
    """Refuse bad flag values before the simulator starts (UsageError, exit 2).

    The embedded simulator's stderr is not shown, so a --motion it would refuse surfaces only as "did not
    become ready"; a NaN --max-duration never times out (every comparison with NaN is false).
    """
    int_at_least("--seed", args.seed, 0)  # the simulator's eye generator takes non-negative seeds only
    positive_finite("--max-duration", args.max_duration)
    if args.motion is not None:
        parse_motion(args.motion)


def _recording_path(args: argparse.Namespace, tree_name: str) -> Path | None:
    """Where the trial will be recorded (None: --no-record), checked writable before anything starts."""
    if args.no_record:
        return None
    if args.record is not None:
        return writable_file("--record", args.record)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    default = Path("recordings") / f"{tree_name}_seed{args.seed}_{stamp}.mcap"
    return writable_file("the default recording (choose a file with --record F, or --no-record)", default)


def run(args: argparse.Namespace) -> int:
    from rvc_bt.executive.session import TrialOptions, parse_goal, run_trial

    interrupt.install()  # SIGTERM ends a trial like Ctrl-C: the skill is halted, zero velocity goes out
    from rvc_bt.tree.load import load_tree

    if not args.tree.is_file():
        raise UsageError(f"{args.tree}: no such tree file")
    _check_flags(args)
    tree = load_tree(args.tree, args.overrides)  # TreeError (exit 2) before anything moves
    recording = _recording_path(args, tree.name)
    if args.json:  # checked now: a path that fails after the trial would lose its summary
        writable_file("--json", args.json)
    goal = parse_goal(args.goal)
    networked = bool(args.connect or args.zenoh_config)
    transport = TransportConfig.from_args(args) if networked else None
    options = TrialOptions(tree=tree, seed=args.seed, goal_px=goal, realtime=args.realtime, transport=transport,
                           listen=tuple(args.listen), ns=args.ns, goal_from_console=args.goal == "console",
                           require_vein=not args.allow_off_vein,
                           calibration_file=args.calibration, weights_file=args.weights,
                           max_duration_s=args.max_duration, motion=args.motion)
    attachment = None
    if recording is not None:
        from rvc_bt.recording.attach import RecordingAttachment

        recording.parent.mkdir(parents=True, exist_ok=True)
        attachment = RecordingAttachment(recording, {"seed": args.seed, "tree": str(args.tree)})
        options.attach = attachment
    console = None
    if args.console is not None:
        from rvc_bt.console.app import Console
        from rvc_bt.devices.embedded_sim import free_loopback_endpoint

        if not options.listen:
            options.listen = (free_loopback_endpoint(),)
        console = Console(TransportConfig(connect=options.listen[:1], ns=args.ns), port=args.console).start()
        print(f"console: {console.url}", flush=True)
    summary: dict[str, Any] = {}
    try:
        result = run_trial(options)
        summary = trial_summary(args.seed, args.tree, tree, result, recording)
    finally:
        if attachment is not None:
            attachment.close(summary or None)
        if console is not None:
            console.close()
    _print(summary)
    if args.json:
        write_summary("--json", args.json, summary)
    return 0 if summary["outcome"] == "success" else 1


def _print(summary: dict[str, Any]) -> None:
    print(f"{summary['outcome'].upper()}: {summary['reason']}")
    print(f"  goal {summary['goal_px']}  XY error {_fmt(summary['xy_error_um'], 'µm')}  "
          f"contact overshoot {_fmt(summary['contact_overshoot_um'], 'µm')}  "
          f"puncture overshoot {_fmt(summary['puncture_overshoot_um'], 'µm')}")
    print(f"  duration {summary['duration_s']:.1f} s simulated ({summary['wall_s']:.1f} s wall)  "
          f"RCM max {_fmt(summary['rcm_error_max_um'], 'µm')}  double puncture {summary['double_puncture']}  "
          f"tissue damage {summary['tissue_damage']}")
    if summary["recording"]:
        print(f"  recording {summary['recording']}")
