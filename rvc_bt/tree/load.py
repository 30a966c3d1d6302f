"""`load_tree`: a tree file → validated specs → py_trees behaviours (no devices), or one TreeError with all problems.

Stages: syntax and top level (with includes and `${...}` substitution), `--set` overrides, structure,
per-node schema, semantics. `check_tree` runs the stages and returns the problems without raising (for
`rvc-bt validate`); `load_tree` raises and builds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from py_trees.behaviour import Behaviour
from pydantic import BaseModel

from rvc_bt.errors import TreeError
from rvc_bt.tree.build import build
from rvc_bt.tree.include import load_document
from rvc_bt.tree.overrides import apply_overrides
from rvc_bt.tree.registry import Registry
from rvc_bt.tree.source import Loc, Problem
from rvc_bt.tree.spec import NodeSpec
from rvc_bt.tree.validate import Validator

# Said of a valid tree without `abort:` (also when its root includes a tree that has one: only the
# including file's counts, docs/trees.md), by `validate` and when a run starts.
NO_ABORT_NOTE = ("no abort policy: a failure, timeout or Ctrl-C only stops the robot, nothing retracts "
                 "(add `abort: {include: abort_policy.yaml}`; docs/trees.md)")


@dataclass
class CheckedTree:
    """The outcome of validation: the display name, the root spec (None if unusable) and every problem."""

    path: Path
    name: str
    spec: NodeSpec | None
    problems: list[Problem]
    abort_spec: NodeSpec | None = None


@dataclass
class LoadedTree:
    """A built tree: the root behaviour, every node by unique name, and the specs behind them."""

    path: Path
    name: str
    root: Behaviour
    nodes: dict[str, Behaviour]
    specs: NodeSpec
    abort: Behaviour | None = None  # the abort policy, run when the tree fails or is interrupted
    abort_specs: NodeSpec | None = None  # the abort policy's specs (None when the file has none)

    def parameters(self) -> dict[str, dict[str, Any]]:
        """Every skill's and condition's parameters as they will run (after `--set`), by node name, JSON-ready:
        what a recording keeps so that a trial says what it ran with."""
        out: dict[str, dict[str, Any]] = {}
        for name, node in self.nodes.items():
            params = getattr(node, "params", None)
            if isinstance(params, BaseModel):
                out[name] = params.model_dump(mode="json")
        return out

    def spec(self, name: str) -> NodeSpec:
        """The spec of the node named `name`, in the tree or its abort policy (KeyError if none)."""
        for top in (self.specs, self.abort_specs):
            for spec in top.walk() if top is not None else ():
                if spec.name == name:
                    return spec
        raise KeyError(name)


def _sort_key(problem: Problem) -> tuple[int, str, int, int]:
    return (0 if problem.path == "--set" else 1, str(problem.loc.file), problem.loc.line, problem.loc.col)


def check_tree(path: Path, overrides: Sequence[str] = (), registry: Registry | None = None) -> CheckedTree:
    """Run every validation stage on the tree file at `path`; never raises for a bad file."""
    registry = registry if registry is not None else Registry.discover()
    problems: list[Problem] = []
    doc = load_document(Path(path), problems)
    if doc is None:
        return CheckedTree(Path(path), Path(path).stem, None, sorted(problems, key=_sort_key))
    tops = [doc.root] if doc.abort is None else [doc.root, doc.abort]
    problems.extend(apply_overrides(tops, overrides, registry, Loc(Path(path), 1, 1)))
    validator = Validator(registry, problems)
    spec = validator.tree(doc.root)
    abort_spec = validator.tree(doc.abort, "abort") if doc.abort is not None else None
    validator.check_names()  # one name space: the tree and its abort policy
    return CheckedTree(Path(path), doc.name, spec, sorted(problems, key=_sort_key), abort_spec)


def load_tree(path: Path, overrides: Sequence[str] = (), registry: Registry | None = None) -> LoadedTree:
    """Validate and build the tree at `path` with `--set` `overrides`; TreeError lists every problem, one a line."""
    registry = registry if registry is not None else Registry.discover()
    checked = check_tree(path, overrides, registry)
    if checked.problems or checked.spec is None:
        raise TreeError("\n".join(str(p) for p in checked.problems) or f"{path}:1:1: the tree did not load")
    nodes: dict[str, Behaviour] = {}
    root = build(checked.spec, registry, nodes)
    abort = build(checked.abort_spec, registry, nodes) if checked.abort_spec is not None else None
    return LoadedTree(path=Path(path), name=checked.name, root=root, nodes=nodes, specs=checked.spec, abort=abort,
                      abort_specs=checked.abort_spec)
