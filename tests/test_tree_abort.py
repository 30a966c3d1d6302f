"""The `abort:` policy node: loaded beside the root, validated like it, one name space with the tree."""

from __future__ import annotations

from pathlib import Path

import pytest

from rvc_bt.errors import TreeError
from rvc_bt.tree.load import load_tree

ROOT = Path(__file__).resolve().parents[1]


def _write(tmp_path: Path, abort: str) -> Path:
    path = tmp_path / "t.yaml"
    path.write_text("version: 1\nroot:\n  skill: Hold\n  name: hold\n" + abort)
    return path


def test_the_protocol_has_an_abort_policy() -> None:
    tree = load_tree(ROOT / "trees/cannulation.yaml")
    assert tree.abort is not None
    names = {n.name for n in tree.abort.iterate()}
    assert {"abort_retract", "abort_hold"} <= names and "abort_retract" in tree.nodes


@pytest.mark.parametrize(("abort", "words"), [
    ("abort: 3\n", "t.yaml:5:8: abort: expected a node mapping (e.g. `skill: Retract`), got 3"),
    ("abort:\n  skill: Hold\n  name: hold\n", "duplicate node name 'hold'"),
    ("abort:\n  skill: Retrakt\n", "did you mean 'Retract'"),
], ids=["not-a-node", "shared-name", "unknown-skill"])
def test_a_bad_abort_policy_is_refused(tmp_path: Path, abort: str, words: str) -> None:
    with pytest.raises(TreeError) as info:
        load_tree(_write(tmp_path, abort))
    assert words in str(info.value)
