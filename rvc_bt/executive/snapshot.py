"""Tree snapshots for viewers (`rvc/bt/snapshot`): every node's id, name, type, status, feedback, parent,
children, plus the context entries the nodes touch — on every change, and as a periodic heartbeat.

Modelled on py_trees_ros's snapshot stream; `rvc-bt watch` and the console render these.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import py_trees

from rvc_bt.plugins.base import Condition, Skill

SNAPSHOT_VERSION = 1


def _kind(node: py_trees.behaviour.Behaviour) -> str:
    if isinstance(node, Skill):
        return "skill"
    if isinstance(node, Condition):
        return "condition"
    if isinstance(node, py_trees.decorators.Decorator):
        return "decorator"
    if isinstance(node, py_trees.composites.Composite):
        return "composite"
    return "behaviour"


def describe_tree(root: py_trees.behaviour.Behaviour) -> list[dict[str, Any]]:
    """One record per node, parents before children."""
    nodes = []
    for node in root.iterate():
        nodes.append({
            "id": str(node.id),
            "name": node.name,
            "type": type(node).__name__,
            "kind": _kind(node),
            "status": node.status.value,
            "message": node.feedback_message,
            "parent": str(node.parent.id) if node.parent is not None else None,
            "children": [str(c.id) for c in node.children],
        })
    return list(reversed(nodes))  # py_trees iterates children first


class SnapshotStream:
    """Builds snapshots and decides when to publish: on any status/message change, else every heartbeat."""

    def __init__(self, root: py_trees.behaviour.Behaviour, publish: Callable[[dict[str, Any]], None],
                 trial_id: str, tree_name: str, heartbeat_s: float = 1.0) -> None:
        self.root = root
        self._publish = publish
        self.trial_id = trial_id
        self.tree_name = tree_name
        self.heartbeat_s = heartbeat_s
        self._last_signature: tuple[tuple[Any, ...], ...] | None = None
        self._last_sent_wall = 0.0
        self.sent = 0
        # While an abort policy runs: why the main tree was halted and its nodes as they stood then
        # ({"status", "reason", "nodes"}), sent with every abort-phase snapshot as "after".
        self.after: dict[str, Any] | None = None

    def snapshot(self, tick: int, stamp_s: float, entries: dict[str, Any], changed: bool,
                 root: py_trees.behaviour.Behaviour | None = None, nodes: list[dict[str, Any]] | None = None,
                 ended: dict[str, Any] | None = None) -> dict[str, Any]:
        """The snapshot of `root` (default: the main tree); `nodes` replaces its live node records (a tree
        as it stood before a halt reset its statuses); `ended` ({"status", "reason"}) marks the trial's last."""
        top = root if root is not None else self.root
        phase = "abort" if top is not self.root else "main"
        out = {"version": SNAPSHOT_VERSION, "trial_id": self.trial_id, "tree": self.tree_name, "tick": tick,
               "stamp_s": stamp_s, "changed": changed, "phase": phase,
               "nodes": describe_tree(top) if nodes is None else nodes, "entries": entries}
        if phase == "abort" and self.after is not None:
            out["after"] = self.after
        if ended is not None:
            out["ended"] = ended
        return out

    def maybe_publish(self, tick: int, stamp_s: float, entries: dict[str, Any], force: bool = False,
                      root: py_trees.behaviour.Behaviour | None = None,
                      nodes: list[dict[str, Any]] | None = None) -> bool:
        """Publish when the tree (or `root`, e.g. the abort policy) changed or the heartbeat is due."""
        top = root if root is not None else self.root
        signature = _signature(top)
        changed = signature != self._last_signature
        now = time.monotonic()
        if not (force or changed or now - self._last_sent_wall >= self.heartbeat_s):
            return False
        self._send(self.snapshot(tick, stamp_s, entries, changed, top, nodes), signature, now)
        return True

    def publish_final(self, tick: int, stamp_s: float, entries: dict[str, Any], ended: dict[str, Any],
                      root: py_trees.behaviour.Behaviour | None = None,
                      nodes: list[dict[str, Any]] | None = None) -> None:
        """The trial's last snapshot: the tree as it ended, with `ended` = {"status", "reason"}, so a
        viewer knows the trial is over (also when the device was lost and nothing else comes)."""
        top = root if root is not None else self.root
        self._send(self.snapshot(tick, stamp_s, entries, True, top, nodes, ended), _signature(top), time.monotonic())

    def _send(self, snapshot: dict[str, Any], signature: tuple[tuple[Any, ...], ...], now: float) -> None:
        self._publish(snapshot)
        self._last_signature = signature
        self._last_sent_wall = now
        self.sent += 1


def _signature(top: py_trees.behaviour.Behaviour) -> tuple[tuple[Any, ...], ...]:
    """What a snapshot's change is judged by: every node's id, status and message (no str(uuid): cheap)."""
    return tuple((n.id, n.status, n.feedback_message) for n in top.iterate())
