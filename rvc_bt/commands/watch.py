"""`rvc-bt watch`: show the live tree of any trial on the Zenoh network in the terminal.

It subscribes to the snapshot key and redraws on every snapshot; a new trial (another trial id) simply
replaces the old one, so it keeps working across restarts. Ctrl-C quits.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from typing import Any

from rvc_bt.errors import UsageError
from rvc_bt.executive.snapshot_view import render_snapshot
from rvc_bt.transport.bus import TypedSubscriber
from rvc_bt.transport.codec import JsonMessage
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, add_transport_arguments, open_session

NAME = "watch"
HELP = "show the live tree of a running trial in the terminal"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_transport_arguments(parser)
    parser.add_argument("--once", action="store_true", help="print the first snapshot and exit")
    parser.add_argument("--timeout", type=float, default=0.0, help="exit after this many seconds (0: never)")
    parser.add_argument("--plain", action="store_true", help="no colours, no screen clearing (for logs)")


def _render(snapshot: Any, colour: bool) -> str:
    """The snapshot as text; a snapshot that still defeats the renderer becomes one line, not a crash."""
    try:
        return render_snapshot(snapshot, colour=colour)
    except Exception as exc:  # a viewer of network data keeps watching; the next snapshot may be fine
        return f"(malformed snapshot: cannot render it: {type(exc).__name__}: {exc})"


def run(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.timeout) and args.timeout >= 0):  # NaN or a negative time read as "never"
        raise UsageError(f"--timeout {args.timeout}: expected a finite number of seconds >= 0 (0: never)")
    config = TransportConfig.from_args(args)
    session = open_session(config)
    arrived = threading.Event()
    latest: list[JsonMessage] = []

    def on_snapshot(message: JsonMessage) -> None:
        if message.kind == "snapshot":
            latest[:] = [message]
            arrived.set()

    sub = TypedSubscriber(session, Keys(config.ns).bt_snapshot, JsonMessage, on_snapshot)
    interactive = sys.stdout.isatty() and not args.plain
    deadline = time.monotonic() + args.timeout if args.timeout > 0 else None
    shown = 0
    try:
        while deadline is None or time.monotonic() < deadline:
            if not arrived.wait(0.2):
                continue
            arrived.clear()
            text = _render(latest[0].data, colour=interactive)
            if interactive:
                sys.stdout.write("\x1b[2J\x1b[H")
            sys.stdout.write(text + "\n")
            if not interactive:
                sys.stdout.write("\n")
            sys.stdout.flush()
            shown += 1
            if args.once:
                break
    except KeyboardInterrupt:
        pass  # Ctrl-C is how a viewer quits; the session closes below
    finally:
        sub.close()
        session.close()
    if not shown and deadline is not None and time.monotonic() >= deadline:
        where = ("connected to " + ", ".join(config.connect)) if config.connect else "no --connect endpoint given"
        sys.stderr.write(f"rvc-bt watch: no tree snapshot on {Keys(config.ns).bt_snapshot} within {args.timeout:g} s "
                         f"({where}); is a trial running with --listen EP, and is EP what --connect names?\n")
    return 0 if shown else 1
