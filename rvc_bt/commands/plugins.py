"""`rvc-bt plugins [--json]`: installed skills and conditions with their parameter schemas, and broken ones."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from rvc_bt.tree.registry import Registry
from rvc_bt.tree.schema import describe_plugins

NAME = "plugins"
HELP = "list installed skills and conditions with their parameter schemas"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print the listing as JSON")


def _range(row: dict[str, Any]) -> str:
    low = f"[{row['min']}" if "min" in row else (f"({row['min_exclusive']}" if "min_exclusive" in row else "")
    high = f"{row['max']}]" if "max" in row else (f"{row['max_exclusive']})" if "max_exclusive" in row else "")
    if not low and not high:
        return ""
    return f"{low or '(-inf'}, {high or 'inf)'}"


def _text(data: dict[str, Any]) -> str:
    lines: list[str] = []
    for kind in ("skills", "conditions"):
        lines.append(f"{kind} ({len(data[kind])}):")
        if not data[kind]:
            lines.append("  (none installed)")
        for plugin in data[kind]:
            lines.append(f"  {plugin['name']}  — {plugin['doc']}  [{plugin['class']}]".replace("  —   [", "  ["))
            for row in plugin["params"]:
                default = "required" if row["required"] else f"default {row['default']!r}"
                unit = f" {row['unit']}" if row["unit"] else ""
                rng = f" in {_range(row)}" if _range(row) else ""
                lines.append(f"      {row['name']}: {row['type']}{unit}, {default}{rng}  {row['description']}".rstrip())
    if data["broken"]:
        lines.append(f"failed to load ({len(data['broken'])}):")
        for b in data["broken"]:
            lines.append(f"  {b['kind']} {b['name']} = {b['target']}: {b['error']}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    data = describe_plugins(Registry.discover())
    sys.stdout.write((json.dumps(data, indent=2, default=str) if args.json else _text(data)) + "\n")
    return 0
