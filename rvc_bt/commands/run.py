"""`rvc-bt run TREE`: run a procedure tree against the embedded simulator (default) or networked devices."""

from __future__ import annotations

import argparse
import re
import time
from pathlib import Path
from typing import Any

from rvc_bt.commands._arg_checks import int_at_least, positive_finite, writable_file
from rvc_bt.commands.sim import parse_motion
from rvc_bt.commands.validate import add_set_argument
from rvc_bt.errors import UsageError
from rvc_bt.evaluation.trial_summary import provenance, trial_summary, weights_used
from rvc_bt.executive import interrupt
from rvc_bt.summary_file import write_summary
from rvc_bt.transport.session import TransportConfig, add_transport_arguments, ns_flag

NAME = "run"
HELP = "run a procedure tree (embedded simulator by default)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("tree", type=Path, help="tree file (YAML)")
    parser.add_argument("--seed", type=int, default=None,
                        help="simulator seed (eye, veins, noise); embedded simulator default 0. With --connect "
                             "it is only what the recording and summary say when the simulator does not report one")
    parser.add_argument("--goal", help="goal pixel X,Y, or `console` to wait for a click in the web console; "
                                       "default: with the embedded simulator a vein near the tip, found in the "
                                       "first frame; with --connect (a real device) wait for a click: a person "
                                       "chooses the target")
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
    parser.add_argument("--keep-console", action="store_true",
                        help="with --console: keep serving the console after the trial ends (its last frame, "
                             "tree and outcome) until Ctrl-C or SIGTERM; the exit code is still the trial's")
    add_transport_arguments(parser)


def _fmt(value: Any, unit: str) -> str:
    return "—" if value is None else f"{value:.1f} {unit}"


def _yes_no(value: bool | None) -> str:
    """"yes" / "no"; "—" when nobody knows (no simulator truth, e.g. real devices)."""
    return "—" if value is None else ("yes" if value else "no")


def _goal(goal_px: Any) -> str:
    """`(259.0, 85.0) px`, or "—" when the trial never had a goal."""
    if not goal_px:
        return "—"
    return f"({float(goal_px[0]):.1f}, {float(goal_px[1]):.1f}) px"


def _check_flags(args: argparse.Namespace) -> None:
    """Refuse bad flag values before the simulator starts (UsageError, exit 2).

    The embedded simulator's stderr is not shown, so a --motion it would refuse surfaces only as "did not
    become ready"; a NaN --max-duration never times out (every comparison with NaN is false).
    """
    if args.seed is not None:
        int_at_least("--seed", args.seed, 0)  # the simulator's eye generator takes non-negative seeds only
    positive_finite("--max-duration", args.max_duration)
    ns_flag(args)  # the embedded simulator would refuse it unseen ("did not become ready")
    if args.motion is not None:
        parse_motion(args.motion)
        if args.connect or args.zenoh_config:  # the eye is the external simulator's: it would be ignored
            raise UsageError(f"--motion {args.motion}: eye motion belongs to the simulator; with --connect start "
                             f"it as `rvc-bt sim --motion {args.motion}`")
    if args.console is not None and not 0 <= args.console <= 65535:
        raise UsageError(f"--console {args.console}: expected a port 0..65535 (0: any free port)")
    if args.keep_console and args.console is None:
        raise UsageError("--keep-console: keeps the console of --console PORT open after the trial; "
                         "add --console PORT (or leave --keep-console out)")


def _known_seed(args: argparse.Namespace, networked: bool) -> int | None:
    """The seed as far as this process knows it: the embedded simulator runs --seed (default 0); an
    external one runs whatever it was started with, so only an explicit --seed says anything (None: unknown)."""
    if networked:
        return args.seed
    return 0 if args.seed is None else args.seed


def _recording_path(args: argparse.Namespace, tree_name: str, seed: int | None) -> Path | None:
    """Where the trial will be recorded (None: --no-record), checked writable before anything starts."""
    if args.no_record:
        return None
    if args.record is not None:
        return writable_file("--record", args.record)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    seed_part = "" if seed is None else f"_seed{seed}"
    slug = re.sub(r"[^A-Za-z0-9_.-]+", "_", tree_name).lstrip(".") or "tree"  # a display name may hold spaces
    default = Path("recordings") / f"{slug}{seed_part}_{stamp}.mcap"
    return writable_file("the default recording (choose a file with --record F, or --no-record)", default)


def run(args: argparse.Namespace) -> int:
    from rvc_bt.executive.session import TrialOptions, parse_goal, run_trial

    interrupt.install()  # SIGTERM ends a trial like Ctrl-C: the skill is halted, zero velocity goes out
    from rvc_bt.tree.load import load_tree

    if args.tree.is_dir():
        raise UsageError(f"{args.tree}: is a folder, not a tree file (expected a YAML file)")
    if not args.tree.is_file():
        raise UsageError(f"{args.tree}: no such tree file")
    _check_flags(args)
    tree = load_tree(args.tree, args.overrides)  # TreeError (exit 2) before anything moves
    if args.weights is not None and weights_used(tree, args.weights) is None:  # as eval refuses unused flags
        raise UsageError(f"--weights {args.weights}: {args.tree} runs no puncture detector (no node needs it); "
                         "leave --weights out")
    networked = bool(args.connect or args.zenoh_config)
    seed = _known_seed(args, networked)
    recording = _recording_path(args, tree.name, seed)
    if args.json:  # checked now: a path that fails after the trial would lose its summary
        writable_file("--json", args.json)
    goal = parse_goal(args.goal)
    transport = TransportConfig.from_args(args) if networked else None
    options = TrialOptions(tree=tree, seed=0 if seed is None else seed, goal_px=goal, realtime=args.realtime,
                           transport=transport, listen=tuple(args.listen), ns=args.ns,
                           goal_from_console=args.goal == "console", require_vein=not args.allow_off_vein,
                           calibration_file=args.calibration, weights_file=args.weights,
                           max_duration_s=args.max_duration, motion=args.motion)
    attachment = None
    if recording is not None:
        from rvc_bt.recording.attach import RecordingAttachment

        recording.parent.mkdir(parents=True, exist_ok=True)
        attachment = RecordingAttachment(recording, {"seed": seed, **provenance(args.tree, tree, args.overrides,
                                                                                args.weights)})
        options.attach = attachment
    console = None
    if args.console is not None:
        from rvc_bt.console.app import Console
        from rvc_bt.devices.embedded_sim import free_loopback_endpoint

        if not options.listen:
            options.listen = (free_loopback_endpoint(),)
        console = Console(TransportConfig(connect=options.listen[:1], ns=args.ns), port=args.console,
                          flag="--console").start()
        print(f"console: {console.url}", flush=True)
    summary: dict[str, Any] = {}
    try:
        result = run_trial(options)
        if attachment is not None:  # the simulator's own report of its seed, where one answered
            seed = attachment.seed
        summary = {**trial_summary(0 if seed is None else seed, args.tree, tree, result, recording), "seed": seed,
                   "weights": weights_used(tree, args.weights), "overrides": list(args.overrides)}
    finally:
        if attachment is not None:
            attachment.close(summary or None)
        if console is not None and not (args.keep_console and summary):
            console.close()
    try:
        _print(summary)
        if args.json:
            write_summary("--json", args.json, summary)
        if console is not None and args.keep_console:
            _keep_serving(console)
    finally:
        if console is not None:
            console.close()  # safe twice
    return 0 if summary["outcome"] == "success" else 1


def _keep_serving(console: Any) -> None:
    """Serve the console (its last frame, tree and entries) until SIGINT/SIGTERM (blocks)."""
    print(f"console: {console.url} (kept open after the trial; Ctrl-C to exit)", flush=True)
    try:
        while not interrupt.take():
            time.sleep(0.2)
    except KeyboardInterrupt:  # interrupt.install()'s handler raises it in this thread
        interrupt.take()


def _print(summary: dict[str, Any]) -> None:
    print(f"{summary['outcome'].upper()}: {summary['reason']}")
    given = f" (given {_goal(summary['goal_given_px'])})" if summary.get("goal_given_px") else ""
    print(f"  goal {_goal(summary['goal_px'])}{given}  XY error {_fmt(summary['xy_error_um'], 'µm')}  "
          f"contact overshoot {_fmt(summary['contact_overshoot_um'], 'µm')}  "
          f"puncture overshoot {_fmt(summary['puncture_overshoot_um'], 'µm')}")
    print(f"  duration {summary['duration_s']:.1f} s simulated ({summary['wall_s']:.1f} s wall)  "
          f"RCM max {_fmt(summary['rcm_error_max_um'], 'µm')}  double puncture {_yes_no(summary['double_puncture'])}  "
          f"tissue damage {_yes_no(summary['tissue_damage'])}")
    if summary["recording"]:
        print(f"  recording {summary['recording']}")
