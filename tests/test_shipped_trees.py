"""Every tree shipped in trees/ validates against the installed plug-ins, and variants differ as documented."""

from __future__ import annotations

from pathlib import Path

import pytest

from rvc_bt.tree.load import load_tree

TREES = sorted((Path(__file__).resolve().parents[1] / "trees").glob("*.yaml"))


def test_there_are_variants() -> None:
    assert {p.stem for p in TREES} >= {"cannulation", "navigate_only", "cannulation_long_hold",
                                      "cannulation_retry_lowering"}


@pytest.mark.parametrize("path", TREES, ids=[p.stem for p in TREES])
def test_shipped_tree_loads(path: Path) -> None:
    tree = load_tree(path)
    assert tree.nodes


def test_long_hold_variant_holds_longer() -> None:
    base = load_tree(TREES[0].parent / "cannulation.yaml").nodes["infuse"]
    long = load_tree(TREES[0].parent / "cannulation_long_hold.yaml").nodes["infuse"]
    assert base.params.duration_s == 2.0  # type: ignore[attr-defined]
    assert long.params.duration_s == 30.0  # type: ignore[attr-defined]


def test_every_motion_in_the_protocol_is_guarded() -> None:
    tree = load_tree(TREES[0].parent / "cannulation.yaml")
    for name in ("navigate", "lower", "insert", "infuse", "retract"):
        parent = tree.nodes[name].parent
        assert type(parent).__name__ == "Guard", f"{name} is not under a guard"
