"""Drawing a loaded tree: unicode text (py_trees.display), Graphviz dot (py_trees' pydot export), SVG via `dot`.

SVG needs the Graphviz `dot` binary; without it `render_svg` raises a UsageError saying how to install it.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import py_trees
from py_trees.behaviour import Behaviour

from rvc_bt.errors import NotAvailableError, UsageError
from rvc_bt.tree.spec import NodeSpec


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


def dot_source(root: Behaviour) -> str:
    """Graphviz dot text of the tree (py_trees.display.dot_tree; needs pydot, not Graphviz)."""
    try:
        graph = py_trees.display.dot_tree(root)
    except ImportError as exc:  # pragma: no cover - pydot is a py_trees dependency
        raise NotAvailableError(f"dot export needs pydot ({exc}); pip install pydot") from exc
    return str(graph.to_string())


def write_dot(root: Behaviour, path: Path) -> None:
    """Write the tree's dot source to `path`."""
    path.write_text(dot_source(root), encoding="utf-8")


def render_svg(root: Behaviour, path: Path, dot_binary: str = "dot") -> None:
    """Render the tree to SVG at `path` through Graphviz `dot`; UsageError if Graphviz is not installed."""
    exe = shutil.which(dot_binary)
    if exe is None:
        raise UsageError(f"--svg {path}: the Graphviz 'dot' program is not installed "
                         "(apt-get install graphviz); --dot FILE writes the dot source without it")
    result = subprocess.run([exe, "-Tsvg", "-o", str(path)], input=dot_source(root), text=True,
                            capture_output=True, timeout=60, check=False)
    if result.returncode != 0:
        raise UsageError(f"--svg {path}: dot exited with {result.returncode}: {result.stderr.strip()}")
