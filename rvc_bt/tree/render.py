"""Drawing a loaded tree: unicode text (py_trees.display), Graphviz dot (py_trees' pydot export), SVG via `dot`.

A tree's abort policy (`abort:`) is drawn too: in dot as a dashed cluster labelled `ABORT_LABEL` beside
the tree (node names are unique across both, so the two graphs never share a node). SVG needs the
Graphviz `dot` binary; without it `render_svg` raises a UsageError saying how to install it.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import py_trees
import pydot
from py_trees.behaviour import Behaviour

from rvc_bt.errors import NotAvailableError, UsageError
from rvc_bt.tree.spec import NodeSpec

#: How the abort policy is labelled wherever a tree is drawn.
ABORT_LABEL = "abort policy (runs when the tree fails, times out or is interrupted)"
#: pydot's pseudo-nodes for default attributes, not behaviours.
_DEFAULTS = ("node", "edge", "graph")


def unicode_text(root: Behaviour, show_status: bool = False) -> str:
    """The tree as py_trees' unicode art (statuses too when `show_status`)."""
    return str(py_trees.display.unicode_tree(root, show_status=show_status))


def node_table(spec: NodeSpec) -> str:
    """One line per node: name, kind/type, its parameters or fields, where it is written."""
    lines = []
    for node in spec.walk():
        what = f"{node.kind} {node.type_name}" if node.type_name else node.kind
        values = node.params if node.params is not None else node.fields
        data = values.model_dump() if values is not None else {}
        text = ", ".join(f"{k}={v}" for k, v in data.items() if v is not None)
        lines.append(f"{node.name:<24} {what:<28} {text:<48} {node.loc}")
    return "\n".join(line.rstrip() for line in lines)


def _dot_graph(root: Behaviour) -> pydot.Dot:
    try:
        return py_trees.display.dot_tree(root)
    except ImportError as exc:  # pragma: no cover - pydot is a py_trees dependency
        raise NotAvailableError(f"dot export needs pydot ({exc}); pip install pydot") from exc


def dot_source(root: Behaviour, abort: Behaviour | None = None) -> str:
    """Graphviz dot text of the tree, and of its abort policy as a labelled cluster when given
    (py_trees.display.dot_tree; needs pydot, not Graphviz)."""
    graph = _dot_graph(root)
    if abort is not None:
        # A subgraph named cluster_* is drawn by Graphviz as a framed, labelled box.
        cluster = pydot.Subgraph("cluster_abort_policy", label=ABORT_LABEL, style="dashed", fontname="times-roman")
        policy = _dot_graph(abort)
        for node in policy.get_nodes():
            if node.get_name().strip('"') not in _DEFAULTS:
                cluster.add_node(node)
        for edge in policy.get_edges():
            cluster.add_edge(edge)
        graph.add_subgraph(cluster)
    return str(graph.to_string())


def write_dot(root: Behaviour, path: Path, abort: Behaviour | None = None) -> None:
    """Write the dot source of the tree (and of its abort policy, when given) to `path`."""
    path.write_text(dot_source(root, abort), encoding="utf-8")


def render_svg(root: Behaviour, path: Path, dot_binary: str = "dot", abort: Behaviour | None = None) -> None:
    """Render the tree (and its abort policy, when given) to SVG at `path` through Graphviz `dot`; blocks
    until `dot` exits (at most 60 s). UsageError if Graphviz is not installed."""
    exe = shutil.which(dot_binary)
    if exe is None:
        raise UsageError(f"--svg {path}: the Graphviz 'dot' program is not installed "
                         "(apt-get install graphviz); --dot FILE writes the dot source without it")
    result = subprocess.run([exe, "-Tsvg", "-o", str(path)], input=dot_source(root, abort), text=True,
                            capture_output=True, timeout=60, check=False)
    if result.returncode != 0:
        raise UsageError(f"--svg {path}: dot exited with {result.returncode}: {result.stderr.strip()}")
