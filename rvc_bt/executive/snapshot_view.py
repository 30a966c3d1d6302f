"""Render a tree snapshot (as published on `rvc/bt/snapshot`) as text: one line per node, indented, with
status marks and feedback — what `rvc-bt watch` prints and tests read.

A snapshot comes off the network, so anything in it may be missing or of the wrong type: a node without
an `id` or a `name` is skipped, a field of the wrong type falls back to its default, a child cycle is cut,
and a snapshot with nothing usable renders its header and a `(malformed snapshot: <reason>)` line.
Rendering never raises.
"""

from __future__ import annotations

from typing import Any

MARKS = {"SUCCESS": "✔", "FAILURE": "✕", "RUNNING": "*", "INVALID": "-"}
COLOURS = {"SUCCESS": "\x1b[32m", "FAILURE": "\x1b[31m", "RUNNING": "\x1b[33m", "INVALID": "\x1b[90m"}


def _usable(node: Any) -> bool:
    """A node record that can be drawn: a mapping with a string/integer `id` and a `name`."""
    if not isinstance(node, dict):
        return False
    node_id = node.get("id")
    return isinstance(node_id, str | int) and not isinstance(node_id, bool) and node.get("name") is not None


def _usable_nodes(raw: Any) -> tuple[dict[Any, dict[str, Any]], str]:
    """Usable nodes by id (a later record of an id replaces an earlier one); plus why none are ("" if some)."""
    if raw is None:
        return {}, "no 'nodes'"
    if not isinstance(raw, list):
        return {}, f"'nodes' is a {type(raw).__name__}, expected a list"
    nodes = {node["id"]: node for node in raw if _usable(node)}
    if nodes:
        return nodes, ""
    if not raw:
        return {}, "'nodes' is empty"
    return {}, f"none of the {len(raw)} node(s) has an 'id' and a 'name'"


def _header(snapshot: dict[str, Any]) -> str:
    stamp = snapshot.get("stamp_s", 0.0)
    stamp_text = f"{stamp:.2f}" if isinstance(stamp, int | float) and not isinstance(stamp, bool) else "?"
    return (f"{snapshot.get('tree', '?')}  trial {snapshot.get('trial_id', '?')}  tick {snapshot.get('tick', 0)}  "
            f"t={stamp_text} s")


def _node_line(node: dict[str, Any], depth: int, colour: bool) -> str:
    status = str(node.get("status", "INVALID"))
    text = f"{'    ' * depth}{MARKS.get(status, '?')} {node['name']} [{node.get('type', '')}]"
    if node.get("message"):
        text += f" — {node['message']}"
    return f"{COLOURS.get(status, '')}{text}\x1b[0m" if colour else text


def _outcome(raw: Any) -> tuple[str, str] | None:
    """(status, reason) of an "ended" or "after" record; None when it is absent or not a usable one."""
    if not isinstance(raw, dict) or not isinstance(raw.get("status"), str):
        return None
    reason = raw.get("reason")
    return raw["status"], reason if isinstance(reason, str) else ""


def _tree_lines(raw_nodes: Any, colour: bool) -> list[str]:
    """One line per node, depth-first from the roots; `(malformed snapshot: …)` lines for what cannot be drawn."""
    lines: list[str] = []
    nodes, reason = _usable_nodes(raw_nodes)
    if reason:
        lines.append(f"(malformed snapshot: {reason})")
    roots = [n for n in nodes.values() if n.get("parent") is None]
    if nodes and not roots:
        lines.append("(malformed snapshot: no node has parent null, so there is no root to draw)")
    # Depth-first with an explicit stack (no recursion on a deep chain); `seen` cuts child cycles.
    seen: set[Any] = set()
    stack: list[tuple[dict[str, Any], int]] = [(root, 0) for root in reversed(roots)]
    while stack:
        node, depth = stack.pop()
        if node["id"] in seen:
            continue
        seen.add(node["id"])
        lines.append(_node_line(node, depth, colour))
        children = node.get("children")
        child_ids = children if isinstance(children, list) else []
        for child_id in reversed(child_ids):
            if isinstance(child_id, str | int) and child_id in nodes and child_id not in seen:
                stack.append((nodes[child_id], depth + 1))
    return lines


def render_snapshot(snapshot: Any, colour: bool = False) -> str:
    """The tree of a snapshot as indented text, then its entries; never raises on a malformed snapshot.

    A trial's last snapshot ("ended") starts with how it ended; an abort policy's ("phase" abort, with
    "after") says why the main tree was halted, and shows that tree as it stood then below the policy's.
    """
    if not isinstance(snapshot, dict):
        return f"(malformed snapshot: a {type(snapshot).__name__}, expected a JSON object)"
    lines = [_header(snapshot)]
    ended = _outcome(snapshot.get("ended"))
    if ended is not None:
        lines.append(f"TRIAL ENDED: {ended[0]}" + (f" — {ended[1]}" if ended[1] else ""))
    after = _outcome(snapshot.get("after")) if snapshot.get("phase") == "abort" else None
    if after is not None:
        lines.append(f"ABORT POLICY — after {after[0]}" + (f": {after[1]}" if after[1] else ""))
    lines += _tree_lines(snapshot.get("nodes"), colour)
    if after is not None:
        lines.append("main tree when halted:")
        lines += ["    " + line for line in _tree_lines(snapshot["after"].get("nodes"), colour)]
    entries = snapshot.get("entries")
    if isinstance(entries, dict) and entries:
        pairs = sorted(entries.items(), key=lambda kv: str(kv[0]))
        lines.append("entries: " + ", ".join(f"{k}={v}" for k, v in pairs))
    return "\n".join(lines)
