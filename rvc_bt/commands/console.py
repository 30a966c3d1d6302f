"""`rvc-bt console`: the web console on localhost, attached to any trial on the Zenoh network.

Start a trial with `rvc-bt run TREE --goal console --listen EP`, then `rvc-bt console --connect EP` and
open the printed address. Ctrl-C or SIGTERM quits. docs/console.md describes the page.
"""

from __future__ import annotations

import argparse
import signal
import sys

from rvc_bt.transport.session import TransportConfig, add_transport_arguments

NAME = "console"
HELP = "web console on localhost: live feed, click-to-goal, tree, scores, abort, e-stop"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--port", type=int, default=8080,
                        help="HTTP port on 127.0.0.1 (default 8080; 0: any free port, printed)")
    add_transport_arguments(parser)


def run(args: argparse.Namespace) -> int:
    from rvc_bt.console.app import Console

    def on_term(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    console = Console(TransportConfig.from_args(args), port=args.port)
    print(f"console: {console.url}", flush=True)
    sys.stdout.flush()
    try:
        console.serve_forever()
    except KeyboardInterrupt:
        pass  # Ctrl-C is how the console is meant to stop; close() runs below
    finally:
        console.close()
    return 0
