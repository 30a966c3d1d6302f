"""Tree files: YAML → validated specs → py_trees behaviours; plug-in discovery; the reactive guard.

Public API: `load_tree`, `check_tree`, `LoadedTree`, `Registry`, `Guard`. The format is documented in
docs/trees.md.
"""

from rvc_bt.tree.guard import ConditionEternalGuard, Guard
from rvc_bt.tree.load import CheckedTree, LoadedTree, check_tree, load_tree
from rvc_bt.tree.registry import Registry
from rvc_bt.tree.source import Loc, Problem
from rvc_bt.tree.spec import NodeSpec

__all__ = ["CheckedTree", "ConditionEternalGuard", "Guard", "LoadedTree", "Loc", "NodeSpec", "Problem",
           "Registry", "check_tree", "load_tree"]
