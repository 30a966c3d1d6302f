"""Tree-file validation: each kind of malformed tree gives its message at the right FILE:LINE:COL, plus
includes with params, include cycles and `--set` overrides."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import Field, ValidationError, create_model
from test_tree_fakes import MoveParams, registry

from rvc_bt.errors import TreeError
from rvc_bt.tree import check_tree, load_tree
from rvc_bt.tree.messages import translate
from rvc_bt.tree.source import Loc, YMap

TREES = Path(__file__).parent / "trees"
BAD = TREES / "bad"

# (file, reported file, line, col, words that must all appear)
MALFORMED = [
    ("syntax", "syntax", 6, 5, ["YAML syntax error", "expected the node content"]),
    ("version", "version", 1, 10, ["unsupported tree format version 2", "expected 1"]),
    ("missing_version", "missing_version", 1, 1, ["missing required key 'version'"]),
    ("root_list", "root_list", 3, 3, ["root:", "expected a node mapping", "got a list"]),
    ("unknown_kind", "unknown_kind", 7, 7, ["root.children[1]", "unknown node kind 'sequense'",
                                            "did you mean 'sequence'?"]),
    ("unknown_skill", "unknown_skill", 6, 14, ["root.children[0].skill", "unknown skill 'Mvoe'",
                                               "did you mean 'Move'?"]),
    ("unknown_param", "unknown_param", 7, 16, ["root.children[0].params.sped_mm_s", "unknown parameter",
                                               "did you mean 'speed_mm_s'?"]),
    ("above_limit", "above_limit", 11, 21, ["root.children[2].params.speed_mm_s: 12.0 is above the limit 2.0"]),
    ("wrong_type", "wrong_type", 7, 23, ["root.children[0].params.ticks", "'many'", "valid integer"]),
    ("missing_memory", "missing_memory", 3, 3, ["root.memory", "missing required field 'memory'"]),
    ("unknown_key", "unknown_key", 5, 3, ["root.chidren", "unknown key 'chidren' for sequence",
                                          "did you mean 'children'?"]),
    ("duplicate_name", "duplicate_name", 7, 7, ["root.children[1]", "duplicate node name 'move'",
                                                "duplicate_name.yaml:6:7"]),
    ("decorator_two_children", "decorator_two_children", 6, 5, ["root.child", "exactly one child",
                                                                "list of 2"]),
    ("missing_child", "missing_child", 3, 3, ["inverter needs exactly one 'child'"]),
    ("empty_children", "empty_children", 5, 13, ["root.children", "at least one child", "empty list"]),
    ("two_kinds", "two_kinds", 4, 3, ["exactly one kind key", "'sequence' and 'selector'"]),
    ("cycle_a", "cycle_b", 7, 16, ["include cycle: cycle_a.yaml → cycle_b.yaml → cycle_a.yaml"]),
    ("missing_include", "missing_include", 6, 16, ["include 'nowhere.yaml': no such file"]),
    ("guard_not_condition", "guard_not_condition", 5, 7, ["root.while[0]", "must be conditions", "got a skill"]),
    ("bad_policy", "bad_policy", 4, 11, ["root.policy", "'success_on_won' is not one of",
                                         "did you mean 'success_on_one'?"]),
    ("selected_unknown", "selected_unknown", 5, 14, ["root.selected[0]", "'mvoe' is not a child of 'watch'",
                                                     "did you mean 'move'?"]),
    ("wrong_leaf_kind", "wrong_leaf_kind", 6, 14, ["'RobotOK' is a condition, not a skill"]),
    ("duplicate_key", "duplicate_key", 4, 22, ["duplicate key 'ticks'"]),
    ("undefined_subst", "undefined_subst", 5, 24, ["undefined substitution ${sped_mm_s}",
                                                   "did you mean 'speed_mm_s'?"]),
    ("include_unknown_param", "include_unknown_param", 7, 16, [
        "root.children[0].params.speed", "insert.yaml declares no parameter 'speed'", "did you mean 'speed_mm_s'?"]),
]


@pytest.mark.parametrize(("stem", "where", "line", "col", "words"), MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_tree_is_reported_at_its_line_and_column(stem: str, where: str, line: int, col: int,
                                                           words: list[str]) -> None:
    path = BAD / f"{stem}.yaml"
    with pytest.raises(TreeError) as info:
        load_tree(path, registry=registry())
    lines = str(info.value).splitlines()
    prefix = f"{BAD / where}.yaml:{line}:{col}: "
    matching = [text for text in lines if text.startswith(prefix)]
    assert matching, f"no error at {prefix!r} in:\n{info.value}"
    assert any(all(word in text for word in words) for text in matching), f"{words} not in {matching}"


def test_every_error_is_reported_not_just_the_first(tmp_path: Path) -> None:
    tree = tmp_path / "many.yaml"
    tree.write_text("version: 1\nroot:\n  sequence: main\n  memory: yes please\n  children:\n"
                    "    - skill: Mvoe\n    - skill: Move\n      params: {speed_mm_s: -1}\n    - condition: Flg\n")
    problems = check_tree(tree, registry=registry()).problems
    text = "\n".join(map(str, problems))
    assert [(p.loc.line, p.loc.col) for p in problems] == [(4, 11), (6, 14), (8, 28), (9, 18)], text
    assert "must be above 0.0" in text and "unknown condition 'Flg'; did you mean 'Flag'?" in text


def test_good_tree_loads_with_include_params_substituted() -> None:
    tree = load_tree(TREES / "good.yaml", registry=registry())
    assert tree.name == "demo"
    insert = tree.nodes["insert"]  # the include's name: replaces the included root's name
    assert [c.name for c in insert.children] == ["insert_move", "retract_anyway"]
    params = tree.nodes["insert_move"].params  # type: ignore[attr-defined]
    assert isinstance(params, MoveParams)
    assert params.speed_mm_s == pytest.approx(0.05)  # from the include site
    assert params.distance_mm == pytest.approx(0.2)  # the included file's default
    assert tree.spec("insert_move").included_from == "insert.yaml"
    assert tree.spec("insert_move").loc.file.name == "insert.yaml"


def test_included_file_error_names_the_included_file(tmp_path: Path) -> None:
    (tmp_path / "sub.yaml").write_text("version: 1\nparams: {v: 0.1}\nroot:\n  skill: Move\n"
                                       "  params: {speed_mm_s: '${v}'}\n")
    (tmp_path / "main.yaml").write_text("version: 1\nroot:\n  sequence: m\n  memory: true\n  children:\n"
                                        "    - include: sub.yaml\n      params: {v: 9.0}\n")
    with pytest.raises(TreeError) as info:
        load_tree(tmp_path / "main.yaml", registry=registry())
    assert str(info.value).startswith(f"{tmp_path / 'sub.yaml'}:5:24: root.children[0]<sub.yaml>.params.speed_mm_s:"
                                      " 9.0 is above the limit 2.0")


def test_set_overrides_a_param_and_a_decorator_field() -> None:
    tree = load_tree(TREES / "good.yaml", ["navigate.speed_mm_s=1.5", "lower_timeout.duration_s=30",
                                           "insert_move.ticks=7", "lower.ticks=2", "watch.policy=success_on_all",
                                           "watch.selected=null"], registry())
    assert tree.nodes["navigate"].params.speed_mm_s == pytest.approx(1.5)  # type: ignore[attr-defined]
    assert tree.nodes["lower_timeout"].duration == pytest.approx(30.0)  # type: ignore[attr-defined]
    assert tree.nodes["insert_move"].params.ticks == 7  # type: ignore[attr-defined]
    assert tree.nodes["lower"].params.ticks == 2  # type: ignore[attr-defined]
    assert tree.spec("watch").fields.policy == "success_on_all"  # type: ignore[union-attr]


@pytest.mark.parametrize(("override", "words"), [
    ("lower_timeot.duration_s=30", ["no node named 'lower_timeot'", "did you mean 'lower_timeout'"]),
    ("navigate.sped_mm_s=0.2", ["node 'navigate' has no parameter 'sped_mm_s'", "did you mean 'speed_mm_s'?"]),
    ("lower_timeout.duration=3", ["has no field 'duration'", "did you mean 'duration_s'?"]),
    ("navigate=3", ["expected NODE.PARAM=VALUE"]),
    ("navigate.speed_mm_s=9", ["root.children[1].child.params.speed_mm_s: 9 is above the limit 2.0",
                               "(from --set navigate.speed_mm_s=9)"]),
], ids=["unknown-node", "unknown-param", "unknown-field", "no-dot", "out-of-range"])
def test_set_errors_name_the_nearest_valid_target(override: str, words: list[str]) -> None:
    with pytest.raises(TreeError) as info:
        load_tree(TREES / "good.yaml", [override], registry())
    text = str(info.value)
    assert all(word in text for word in words), text
    assert text.startswith(str(TREES))


def test_default_leaf_names_are_snake_case_and_addressable() -> None:
    tree = load_tree(TREES / "good.yaml", registry=registry())
    assert "robot_ok" in tree.nodes  # RobotOK with no name:
    assert tree.nodes["robot_ok"].name == "robot_ok"


NAN_TREE = "version: 1\nroot:\n  sequence: main\n  memory: true\n  children:\n    - skill: Move\n      name: m\n"


@pytest.mark.parametrize(("value", "message"), [
    (".nan", "speed_mm_s: nan is not a number (expected at most 2.0)"),
    (".inf", "speed_mm_s: inf is above the limit 2.0"),
    ("-.inf", "speed_mm_s: -inf must be above 0.0"),
], ids=["nan", "inf", "minus-inf"])
def test_a_non_finite_parameter_is_named_for_what_it_is(tmp_path: Path, value: str, message: str) -> None:
    tree = tmp_path / "nan.yaml"
    tree.write_text(NAN_TREE + f"      params:\n        speed_mm_s: {value}\n")
    problems = [str(p) for p in check_tree(tree, registry=registry()).problems]
    assert problems == [f"{tree}:9:21: root.children[0].params.{message}"]


def test_a_nan_from_set_is_not_a_number_either(tmp_path: Path) -> None:
    tree = tmp_path / "nan_set.yaml"
    tree.write_text(NAN_TREE)
    problems = [str(p) for p in check_tree(tree, ["m.distance_mm=nan"], registry=registry()).problems]
    assert len(problems) == 1
    assert "distance_mm: 'nan' is not a number (expected at most 5.0) (from --set m.distance_mm=nan)" in problems[0]


@pytest.mark.parametrize(("bound", "expected"), [
    ({"ge": 1.0}, "nan is not a number (expected at least 1.0)"),
    ({"gt": 1.0}, "nan is not a number (expected above 1.0)"),
    ({"lt": 1.0}, "nan is not a number (expected below 1.0)"),
    ({"le": 1.0}, "nan is not a number (expected at most 1.0)"),
], ids=["ge", "gt", "lt", "le"])
def test_nan_against_each_kind_of_bound(bound: dict[str, float], expected: str) -> None:
    params = create_model("Params", x=(float, Field(0.5, **bound)))  # type: ignore[call-overload]
    where = YMap(Loc(Path("t.yaml"), 3, 5))
    where.set("x", float("nan"), Loc(Path("t.yaml"), 4, 12))
    with pytest.raises(ValidationError) as info:
        params(**where)
    problems = translate(info.value, where, "root.params", params, "parameter")
    assert [str(p) for p in problems] == [f"t.yaml:4:12: root.params.x: {expected}"]
