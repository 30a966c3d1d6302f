"""`rvc-bt validate TREE... [--set NODE.PARAM=VALUE]`: check tree files without devices; exit 2 on any error."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rvc_bt.tree.load import NO_ABORT_NOTE, check_tree
from rvc_bt.tree.registry import Registry

NAME = "validate"
HELP = "check tree files (syntax, structure, parameters, includes); exit 2 if any is invalid"


def add_set_argument(parser: argparse.ArgumentParser) -> None:
    """The `--set NODE.PARAM=VALUE` flag shared by validate, show (and run)."""
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="override a node's parameter or field before validation (repeatable)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("trees", nargs="+", type=Path, metavar="TREE", help="tree files (YAML)")
    add_set_argument(parser)


def run(args: argparse.Namespace) -> int:
    registry = Registry.discover()
    bad = 0
    for path in args.trees:
        checked = check_tree(path, args.overrides, registry)
        if checked.problems:
            bad += 1
            for problem in checked.problems:
                sys.stdout.write(f"{problem}\n")
        else:
            sys.stdout.write(f"{path}: ok\n")
            if checked.abort_spec is None:
                sys.stderr.write(f"{path}: note: {NO_ABORT_NOTE}\n")
    if bad:
        sys.stderr.write(f"rvc-bt validate: {bad} of {len(args.trees)} tree file(s) invalid\n")
        return 2
    return 0
