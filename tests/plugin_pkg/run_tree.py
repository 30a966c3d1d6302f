"""Load a tree with the installed plug-ins and tick it to completion with a small context (test helper)."""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import py_trees

from rvc_bt.tree import load_tree


class Robot:
    def __init__(self) -> None:
        self.stops: list[str] = []

    def stop(self, reason: str) -> None:
        self.stops.append(reason)


@dataclass
class Context:
    robot: Robot = field(default_factory=Robot)
    shared: dict[str, Any] = field(default_factory=dict)


def main(path: str) -> int:
    tree = load_tree(Path(path))
    context = Context()
    bt = py_trees.trees.BehaviourTree(tree.root)
    bt.setup(context=context)
    ticks = 0
    while ticks < 50:
        bt.tick()
        ticks += 1
        if tree.root.status != py_trees.common.Status.RUNNING:
            break
    counts = context.shared.get("ticks", {})
    print(f"status={tree.root.status.value} ticks={ticks} counts={counts} stops={context.robot.stops}")
    return 0 if tree.root.status == py_trees.common.Status.SUCCESS else 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1]))
