"""`rvc-bt replay RECORDING`: print the tree at chosen times, or republish the trial over Zenoh."""

from __future__ import annotations

import argparse
import functools
import math
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, TypeVar

from rvc_bt.commands._arg_checks import positive_finite
from rvc_bt.errors import UsageError
from rvc_bt.transport.session import TransportConfig, add_transport_arguments

if TYPE_CHECKING:
    from rvc_bt.recording.reader import Recording

_T = TypeVar("_T")

NAME = "replay"
MAX_STEP_PRINTS = 100_000  # --step prints the tree this many times at most (a typo such as 1e-9 would never end)
HELP = "step through a recorded trial (tree at any time) or republish its frames, states and snapshots"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", type=Path, help="trial recording (.mcap)")
    parser.add_argument("--at", type=float, action="append", default=[], metavar="T",
                        help="print the tree T seconds into the trial (repeatable); no republishing")
    parser.add_argument("--step", type=float, metavar="S", help="print the tree every S seconds; no republishing")
    parser.add_argument("--speed", type=float, default=1.0, help="republish speed (2 = twice as fast)")
    add_transport_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from rvc_bt.executive.snapshot_view import render_snapshot
    from rvc_bt.recording.reader import read_recording
    from rvc_bt.replay.player import republish, tree_at
    from rvc_bt.transport.keys import Keys
    from rvc_bt.transport.session import open_session

    positive_finite("--speed", args.speed)
    if args.step is not None:
        positive_finite("--step", args.step)
    for t in args.at:
        if not math.isfinite(t) or t < 0:
            raise UsageError(f"--at {t}: expected a finite time in seconds, at or after 0 (the trial's start)")
    rec = read_recording(args.recording)
    if not rec.complete:
        print(f"note: {args.recording} {rec.shortfall}; replaying up to its last readable data")
    times = list(args.at)
    if args.step is not None:
        n = int(rec.duration_s / args.step) + 1
        if n > MAX_STEP_PRINTS:
            raise UsageError(f"--step {args.step}: would print the tree {n} times over the {rec.duration_s:.1f} s "
                             f"trial (at most {MAX_STEP_PRINTS}); choose a larger step")
        times += [i * args.step for i in range(n)]
    if times:
        end_s = rec.duration_s
        for t in sorted(times):
            snap = _readable(rec, functools.partial(tree_at, rec, t))
            print(f"--- t = {t:.2f} s ---")
            if t > end_s + 1e-9:
                print(f"(t is past the end of the recording, {end_s:.1f} s: showing the last tree)")
            print(render_snapshot(snap) if snap else "(no snapshot yet)")  # as `watch` prints it
        return 0
    session = open_session(TransportConfig.from_args(args))
    try:
        counts = _readable(rec, lambda: republish(rec, session, Keys(args.ns), threading.Event(), args.speed,
                                                  wait_for_subscriber_s=2.0))
    except KeyboardInterrupt:
        return 0
    finally:
        session.close()
    print(f"republished {counts['frame']} frames, {counts['state']} states, {counts['snapshot']} snapshots")
    return 0


def _readable(rec: Recording, work: Callable[[], _T]) -> _T:
    """`work()` on `rec`; a message without the fields this version reads is a usage error naming the file."""
    try:
        return work()
    except (KeyError, TypeError, IndexError) as exc:
        raise UsageError(f"recording {str(rec.path)!r}: a message does not have the fields this version of "
                         f"rvc-bt reads ({type(exc).__name__}: {exc})") from exc
