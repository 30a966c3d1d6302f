"""`rvc-bt show TREE [--set ...] [--dot F] [--svg F] [--table]`: draw a tree (unicode; dot/SVG via Graphviz).

The abort policy (`abort:`), when the file has one, is drawn after the tree under its own heading in the
text and the table, and as a labelled cluster in dot and SVG.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from rvc_bt.commands._arg_checks import writable_file
from rvc_bt.commands.validate import add_set_argument
from rvc_bt.tree.load import load_tree
from rvc_bt.tree.render import ABORT_LABEL, node_table, render_svg, unicode_text, write_dot

NAME = "show"
HELP = "draw a tree file as text, Graphviz dot or SVG"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("tree", type=Path, metavar="TREE", help="tree file (YAML)")
    add_set_argument(parser)
    parser.add_argument("--dot", type=Path, metavar="F", help="also write Graphviz dot source to F")
    parser.add_argument("--svg", type=Path, metavar="F", help="also render SVG to F (needs Graphviz `dot`)")
    parser.add_argument("--table", action="store_true", help="also list each node's parameters and location")


def run(args: argparse.Namespace) -> int:
    for flag, out in (("--dot", args.dot), ("--svg", args.svg)):
        if out is not None:  # before anything is drawn: a bad path is a usage error, not a traceback
            writable_file(flag, out)
    tree = load_tree(args.tree, args.overrides)
    sys.stdout.write(f"{tree.name} ({args.tree})\n{unicode_text(tree.root)}\n")
    if tree.abort is not None:
        sys.stdout.write(f"{ABORT_LABEL}:\n{unicode_text(tree.abort)}\n")
    if args.table:
        sys.stdout.write(node_table(tree.specs) + "\n")
        if tree.abort_specs is not None:
            sys.stdout.write(f"{ABORT_LABEL}:\n{node_table(tree.abort_specs)}\n")
    for out in (args.dot, args.svg):
        if out is not None:
            out.parent.mkdir(parents=True, exist_ok=True)  # writable_file found it creatable
    if args.dot is not None:
        write_dot(tree.root, args.dot, tree.abort)
        sys.stdout.write(f"wrote {args.dot}\n")
    if args.svg is not None:
        render_svg(tree.root, args.svg, abort=tree.abort)
        sys.stdout.write(f"wrote {args.svg}\n")
    return 0
