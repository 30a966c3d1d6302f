"""Hostile tree YAML: an alias inside its own anchor (a cycle) and nesting past `MAX_DEPTH` are reported as
problems at FILE:LINE:COL by `parse_text`, `check_tree` and `rvc-bt validate` — never a RecursionError.
Odd inputs say what they are in YAML's words: a file that is a list, a folder, a broken included file."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
from test_tree_fakes import registry

from rvc_bt.cli import main
from rvc_bt.tree import check_tree, load_tree, source
from rvc_bt.tree.registry import Registry
from rvc_bt.tree.source import MAX_DEPTH, MAX_NODES, parse_text


def _nested_tree(levels: int) -> str:
    """A tree of `levels` sequences, each the only child of the one above (2 YAML levels a sequence)."""
    opening = "".join(f"{{sequence: s{i}, memory: true, children: [" for i in range(levels))
    return f"version: 1\nroot: {opening}{{skill: Move}}{']}' * levels}\n"


# Level 101 of 300 nested sequences: s_k sits at level 2 + 2k, its children list at 3 + 2k, so s49's list.
_DEEP_TREE_COL = _nested_tree(300).splitlines()[1].index("[", _nested_tree(300).splitlines()[1].index("s49,")) + 1

# (id, text, line, col, words that must all appear in the problem)
HOSTILE = [
    ("self_alias", "version: 1\nroot: &r {sequence: s, memory: true, children: [*r]}\n", 2, 49,
     ["alias *r refers to &r, which contains it", "cycle"]),
    ("alias_in_grandchild", "version: 1\nroot:\n  sequence: s\n  memory: true\n  children:\n"
     "    - &a {sequence: t, memory: true, children: [{inverter: i, child: *a}]}\n", 6, 70,
     ["alias *a refers to &a", "cycle"]),
    ("merge_key_cycle", "version: 1\nroot: &x {<<: *x}\n", 2, 15, ["alias *x refers to &x", "cycle"]),
    # The document mapping is level 1, so the 100th '[' (column 6 + 100) opens level 101.
    ("deep_lists", "version: 1\nroot: " + "[" * 300 + "]" * 300 + "\n", 2, 106,
     [f"nested deeper than {MAX_DEPTH} levels"]),
    ("deep_tree", _nested_tree(300), 2, _DEEP_TREE_COL, [f"nested deeper than {MAX_DEPTH} levels"]),
    # 60 written levels under `b`, then *a brings 60 more: level 101 is inside the copy that *a (line 2,
    # column 64) stands for, and a copy's contents are placed at its alias.
    ("deep_through_alias", "a: &a " + "[" * 60 + "]" * 60 + "\nb: " + "[" * 60 + "*a" + "]" * 60 + "\n",
     2, 64, [f"nested deeper than {MAX_DEPTH} levels", "once aliases are expanded"]),
]
IDS = [case[0] for case in HOSTILE]


@pytest.fixture(autouse=True)
def _fake_plugins(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(Registry, "discover", classmethod(lambda cls: registry()))


@pytest.mark.parametrize(("name", "text", "line", "col", "words"), HOSTILE, ids=IDS)
def test_parse_text_reports_one_problem_at_the_place(name: str, text: str, line: int, col: int,
                                                     words: list[str]) -> None:
    path = Path(f"{name}.yaml")
    data, problems = parse_text(text, path)
    assert data is None
    assert len(problems) == 1, problems
    assert (problems[0].loc.file, problems[0].loc.line, problems[0].loc.col) == (path, line, col)
    assert all(word in problems[0].message for word in words), problems[0].message


@pytest.mark.parametrize(("name", "text", "line", "col", "words"), HOSTILE, ids=IDS)
def test_check_tree_reports_it_at_file_line_col(tmp_path: Path, name: str, text: str, line: int, col: int,
                                                words: list[str]) -> None:
    tree = tmp_path / f"{name}.yaml"
    tree.write_text(text)
    texts = [str(problem) for problem in check_tree(tree, registry=registry()).problems]
    assert len(texts) == 1, texts
    assert texts[0].startswith(f"{tree}:{line}:{col}: ")
    assert all(word in texts[0] for word in words), texts[0]


@pytest.mark.parametrize(("name", "text", "line", "col", "words"), HOSTILE, ids=IDS)
def test_validate_command_prints_it_and_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str,
                                                text: str, line: int, col: int, words: list[str]) -> None:
    tree = tmp_path / f"{name}.yaml"
    tree.write_text(text)
    assert main(["validate", str(tree)]) == 2
    captured = capsys.readouterr()
    out = captured.out.splitlines()
    assert len(out) == 1 and out[0].startswith(f"{tree}:{line}:{col}: "), captured.out
    assert all(word in out[0] for word in words), out[0]
    assert "Traceback" not in captured.err and "1 of 1 tree file(s) invalid" in captured.err


def test_a_tree_nested_just_under_the_limit_still_loads(tmp_path: Path) -> None:
    tree = tmp_path / "deep_ok.yaml"
    levels = (MAX_DEPTH - 2) // 2  # the document mapping, then 2 levels a sequence, then the leaf mapping
    tree.write_text(_nested_tree(levels))
    assert check_tree(tree, registry=registry()).problems == []
    loaded = load_tree(tree, registry=registry())
    node, depth = loaded.root, 0
    while node.children:
        node, depth = node.children[0], depth + 1
    assert depth == levels and type(node).__name__ == "Move"


def test_an_alias_of_a_finished_mapping_is_still_allowed() -> None:
    data, problems = parse_text("a: &a {x: 1}\nb: [*a, *a]\n", Path("ok.yaml"))
    assert problems == []
    assert data["b"] == [{"x": 1}, {"x": 1}]


def test_a_recursion_error_past_the_checks_is_a_problem_at_line_1(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(source, "MAX_DEPTH", 10**9)  # let the nesting through to PyYAML's recursive composer
    path = Path("very_deep.yaml")
    data, problems = parse_text("root: " + "[" * 1000 + "]" * 1000 + "\n", path)
    assert data is None
    assert [(p.loc.file, p.loc.line, p.loc.col) for p in problems] == [(path, 1, 1)]
    assert "nests too deeply" in problems[0].message and "recursion" in problems[0].message


def test_aliases_that_multiply_are_refused_before_they_expand(tmp_path: Path) -> None:
    # Nine levels of ten aliases each name 10⁹ scalars in a dozen lines ("billion laughs").
    lines = ['a0: &a0 ["x"]']
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, 10)]
    lines += ["root: {sequence: s, memory: true, children: [*a9]}"]
    path = tmp_path / "laughs.yaml"
    path.write_text("\n".join(lines) + "\n")
    started = time.monotonic()
    _, problems = parse_text(path.read_text(), path)
    assert time.monotonic() - started < 5.0
    assert len(problems) == 1 and f"more than {MAX_NODES}" in str(problems[0]), problems
    assert str(problems[0]).startswith(f"{path}:")


@pytest.mark.parametrize(("text", "got"), [
    ("- a\n- b\n", "got a list of 2"), ("just text\n", "got the text 'just text'"), ("3\n", "got 3"),
], ids=["list", "text", "number"])
def test_a_file_that_is_not_a_mapping_says_what_it_is_in_yaml_words(tmp_path: Path, text: str, got: str) -> None:
    tree = tmp_path / "top.yaml"
    tree.write_text(text)
    problems = [str(p) for p in check_tree(tree, registry=registry()).problems]
    assert problems == [f"{tree}:1:1: the file must be a mapping with version and root, {got}"]


def test_no_internal_type_name_leaks_into_a_message(tmp_path: Path) -> None:
    tree = tmp_path / "shapes.yaml"
    tree.write_text("version: 1\nroot:\n  sequence: s\n  memory: true\n  children: {skill: Move}\n")
    text = "\n".join(str(p) for p in check_tree(tree, registry=registry()).problems)
    assert "expected a list of nodes, got a mapping" in text
    assert "YMap" not in text and "YList" not in text


def test_including_a_folder_says_it_is_a_folder(tmp_path: Path) -> None:
    (tmp_path / "parts").mkdir()
    tree = tmp_path / "main.yaml"
    tree.write_text("version: 1\nroot:\n  include: parts\n")
    problems = [str(p) for p in check_tree(tree, registry=registry()).problems]
    assert problems == [f"{tree}:3:12: root: include 'parts': is a folder (looked at {tmp_path / 'parts'}); "
                        "expected a tree file, e.g. insert.yaml, relative to the including file"]


def test_validating_a_folder_says_it_is_a_folder(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", str(tmp_path)]) == 2
    assert capsys.readouterr().out == f"{tmp_path}:1:1: is a folder, not a tree file (expected a YAML file)\n"


@pytest.mark.parametrize(("sub_text", "main_text", "expected"), [
    ("version: 1\nroot:\n  skill: Move\n   params: [\n",
     "version: 1\nroot:\n  sequence: m\n  memory: true\n  children:\n    - include: sub.yaml\n",
     "{sub}:4:10: YAML syntax error: mapping values are not allowed here (included from {tree}:6:16 at "
     "root.children[0])"),
    ("root: {skill: Move}\n", "version: 1\nroot:\n  include: sub.yaml\n",
     "{sub}:1:1: missing required key 'version' (expected version: 1) (included from {tree}:3:12 at root)"),
], ids=["yaml-syntax", "top-level-key"])
def test_an_error_in_an_included_file_names_where_it_was_included(tmp_path: Path, sub_text: str, main_text: str,
                                                                   expected: str) -> None:
    (tmp_path / "sub.yaml").write_text(sub_text)
    tree = tmp_path / "main.yaml"
    tree.write_text(main_text)
    problems = [str(p) for p in check_tree(tree, registry=registry()).problems]
    assert problems == [expected.format(sub=tmp_path / "sub.yaml", tree=tree)]
