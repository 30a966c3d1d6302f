"""`rvc-bt run TREE`: run a procedure tree against the embedded simulator or networked devices."""

from __future__ import annotations

import argparse
from pathlib import Path

from rvc_bt.errors import NotAvailableError, UsageError

NAME = "run"
HELP = "run a procedure tree (embedded simulator by default)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("tree", type=Path, help="tree file (YAML)")
    parser.add_argument("--seed", type=int, default=0, help="simulator seed (eye, veins, noise)")
    parser.add_argument("--goal", help="goal pixel X,Y; default: a vein in view chosen automatically")
    parser.add_argument("--realtime", action="store_true", help="wall-clock time instead of lockstep")
    parser.add_argument("--json", type=Path, help="write the run summary as JSON to this file")


def run(args: argparse.Namespace) -> int:
    if not args.tree.is_file():
        raise UsageError(f"{args.tree}: no such tree file")
    raise NotAvailableError(
        "the behaviour-tree executive is not built yet (issue 6: YAML trees, skills, `run`). "
        "What exists: `rvc-bt bench mpc` (the RCM-constrained MPC)."
    )
