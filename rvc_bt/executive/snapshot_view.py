"""Render a tree snapshot (as published on `rvc/bt/snapshot`) as text: one line per node, indented, with
status marks and feedback — what `rvc-bt watch` prints and tests read."""

from __future__ import annotations

from typing import Any

MARKS = {"SUCCESS": "✔", "FAILURE": "✕", "RUNNING": "*", "INVALID": "-"}


def render_snapshot(snapshot: dict[str, Any], colour: bool = False) -> str:
    """The tree of a snapshot as indented text, then its entries."""
    nodes = {n["id"]: n for n in snapshot.get("nodes", [])}
    roots = [n for n in nodes.values() if n.get("parent") is None]
    colours = {"SUCCESS": "\x1b[32m", "FAILURE": "\x1b[31m", "RUNNING": "\x1b[33m", "INVALID": "\x1b[90m"}
    lines = [f"{snapshot.get('tree', '?')}  trial {snapshot.get('trial_id', '?')}  tick {snapshot.get('tick', 0)}  "
             f"t={snapshot.get('stamp_s', 0.0):.2f} s"]

    def visit(node: dict[str, Any], depth: int) -> None:
        status = str(node.get("status", "INVALID"))
        mark = MARKS.get(status, "?")
        text = f"{'    ' * depth}{mark} {node['name']} [{node.get('type', '')}]"
        if node.get("message"):
            text += f" — {node['message']}"
        if colour:
            text = f"{colours.get(status, '')}{text}\x1b[0m"
        lines.append(text)
        for child_id in node.get("children", []):
            if child_id in nodes:
                visit(nodes[child_id], depth + 1)

    for root in roots:
        visit(root, 0)
    entries = snapshot.get("entries") or {}
    if entries:
        lines.append("entries: " + ", ".join(f"{k}={v}" for k, v in sorted(entries.items())))
    return "\n".join(lines)
