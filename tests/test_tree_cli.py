"""`rvc-bt validate`, `rvc-bt show` (the abort policy included) and `rvc-bt plugins` in-process, with the test
plug-ins registered."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from test_tree_fakes import registry

from rvc_bt.cli import main
from rvc_bt.tree.registry import Registry

TREES = Path(__file__).parent / "trees"


@pytest.fixture(autouse=True)
def _fake_plugins(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(Registry, "discover", classmethod(lambda cls: registry()))


def test_validate_ok_and_invalid_exit_codes(capsys: pytest.CaptureFixture[str]) -> None:
    good = TREES / "good.yaml"
    assert main(["validate", str(good)]) == 0
    assert capsys.readouterr().out == f"{good}: ok\n"
    bad = TREES / "bad" / "unknown_skill.yaml"
    assert main(["validate", str(good), str(bad)]) == 2
    captured = capsys.readouterr()
    assert captured.out.splitlines() == [
        f"{good}: ok", f"{bad}:6:14: root.children[0].skill: unknown skill 'Mvoe'; did you mean 'Move'?"]
    assert "1 of 2 tree file(s) invalid" in captured.err


def test_validate_with_set(capsys: pytest.CaptureFixture[str]) -> None:
    good = TREES / "good.yaml"
    assert main(["validate", str(good), "--set", "lower_timeout.duration_s=30"]) == 0
    assert main(["validate", str(good), "--set", "lower_timeout.duration_s=-1"]) == 2
    assert "root.children[2].duration_s: -1 must be above 0.0" in capsys.readouterr().out


def test_show_prints_the_unicode_tree_and_writes_dot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    dot = tmp_path / "tree.dot"
    assert main(["show", str(TREES / "good.yaml"), "--table", "--dot", str(dot)]) == 0
    out = capsys.readouterr().out
    assert "{-} demo" in out and "--> navigate" in out and "/_/ watch" in out
    assert "lower_timeout" in out and "duration_s=20.0" in out  # the table
    text = dot.read_text()
    assert text.startswith("digraph")
    assert all(name in text for name in ("navigate_safely", "frame_fresh", "insert_move", "watch"))


def test_show_svg_needs_graphviz(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    svg = tmp_path / "tree.svg"
    code = main(["show", str(TREES / "good.yaml"), "--svg", str(svg)])
    if shutil.which("dot") is None:
        assert code == 2
        assert "apt-get install graphviz" in capsys.readouterr().err
        assert not svg.exists()
    else:
        assert code == 0
        assert "<svg" in svg.read_text()


def test_show_of_an_invalid_tree_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["show", str(TREES / "bad" / "version.yaml")]) == 2
    assert "version.yaml:1:10: version: unsupported tree format version 2" in capsys.readouterr().err


def test_plugins_json_lists_schemas(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plugins", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    move = next(s for s in data["skills"] if s["name"] == "Move")
    speed = next(p for p in move["params"] if p["name"] == "speed_mm_s")
    assert speed == {"name": "speed_mm_s", "type": "float", "required": False, "unit": "mm/s", "default": 0.1,
                     "min_exclusive": 0.0, "max": 2.0, "description": "tip speed"}
    flag = next(c for c in data["conditions"] if c["name"] == "Flag")
    assert flag["params"][0]["required"] is True and "default" not in flag["params"][0]
    assert data["broken"] == []


WITH_ABORT = ("version: 1\nname: guarded\nroot:\n  sequence: main\n  memory: true\n  children:\n"
              "    - {skill: Move, name: go}\n"
              "abort:\n  selector: policy\n  memory: true\n  children:\n"
              "    - {skill: Move, name: back, params: {speed_mm_s: 0.3}}\n    - {skill: Stay, name: still}\n")


def test_show_draws_the_abort_policy_after_the_tree(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    tree = tmp_path / "t.yaml"
    tree.write_text(WITH_ABORT)
    dot = tmp_path / "t.dot"
    assert main(["show", str(tree), "--table", "--dot", str(dot)]) == 0
    out = capsys.readouterr().out
    heading = "abort policy (runs when the tree fails, times out or is interrupted):"
    assert out.count(heading) == 2, out  # after the text tree, and after the table
    tree_text, policy_text_and_table, policy_table = out.split(heading)
    policy_text, tree_table = policy_text_and_table.strip().split("\n\n")
    assert "{-} main" in tree_text and "--> go" in tree_text and "back" not in tree_text
    assert policy_text.splitlines() == ["{o} policy", "    --> back", "    --> still"]
    assert [line.split()[0] for line in tree_table.splitlines()] == ["main", "go"]
    policy_rows = policy_table.strip().splitlines()[:-1]  # the last line is "wrote t.dot"
    assert [line.split()[0] for line in policy_rows] == ["policy", "back", "still"]
    assert "speed_mm_s=0.3" in policy_rows[1] and policy_rows[1].endswith(f"{tree}:12:8")
    source = dot.read_text()
    assert "subgraph cluster_abort_policy {" in source and 'label="abort policy' in source
    cluster = source.split("subgraph cluster_abort_policy {", 1)[1]
    assert all(name in cluster for name in ("policy ->", "back", "still")) and "go " not in cluster


def test_show_of_a_tree_without_abort_has_no_abort_heading(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["show", str(TREES / "good.yaml"), "--table"]) == 0
    assert "abort policy" not in capsys.readouterr().out


def test_validate_set_reaches_the_abort_policy(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    tree = tmp_path / "t.yaml"
    tree.write_text(WITH_ABORT)
    assert main(["validate", str(tree), "--set", "back.speed_mm_s=0.2"]) == 0
    assert main(["validate", str(tree), "--set", "back.speed_mm_s=9"]) == 2
    assert "abort.children[0].params.speed_mm_s: 9 is above the limit 2.0 (from --set back.speed_mm_s=9)" in \
        capsys.readouterr().out



def test_validate_notes_a_tree_without_an_abort_policy(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Also a variant whose root includes a tree that has one: only the including file's `abort:` counts."""
    protocol = tmp_path / "protocol.yaml"
    protocol.write_text("version: 1\nname: protocol\nroot: {skill: Move, name: go}\n"
                        "abort: {skill: Move, name: back}\n")
    variant = tmp_path / "variant.yaml"
    variant.write_text("version: 1\nname: variant\nroot: {include: protocol.yaml, name: wrapped}\n")
    assert main(["validate", str(protocol), str(variant)]) == 0
    captured = capsys.readouterr()
    assert captured.out.splitlines() == [f"{protocol}: ok", f"{variant}: ok"]  # stdout unchanged for scripts
    assert captured.err.splitlines() == [f"{variant}: note: no abort policy: a failure, timeout or Ctrl-C only "
                                         "stops the robot, nothing retracts (add `abort: {include: "
                                         "abort_policy.yaml}`; docs/trees.md)"]
