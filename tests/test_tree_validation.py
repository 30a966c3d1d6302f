"""Tree-file validation: each kind of malformed tree gives its message at the right FILE:LINE:COL, plus
includes with params, include cycles, `--set` overrides (the abort policy's nodes too), node names,
booleans against numbers, and one message per root cause."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import Field, ValidationError, create_model
from test_tree_fakes import MoveParams, registry

from rvc_bt.errors import TreeError
from rvc_bt.tree import check_tree, load_tree
from rvc_bt.tree.messages import translate
from rvc_bt.tree.scalars import bool_number_problems
from rvc_bt.tree.source import Loc, YList, YMap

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


def _problems(tmp_path: Path, text: str, overrides: tuple[str, ...] = ()) -> list[str]:
    """Every problem `check_tree` finds in a tree file with body `text`, as printed."""
    tree = tmp_path / "t.yaml"
    tree.write_text(text)
    return [str(p) for p in check_tree(tree, list(overrides), registry=registry()).problems]


REPEAT = "version: 1\nroot:\n  repeat: again\n  num_success: {}\n  child: {{skill: Move}}\n"


@pytest.mark.parametrize("count", ["0", "-2"], ids=["zero", "minus-two"])
def test_repeat_count_must_be_at_least_one_or_minus_one(tmp_path: Path, count: str) -> None:
    problems = _problems(tmp_path, REPEAT.format(count))
    assert problems == [f"{tmp_path / 't.yaml'}:4:16: root.num_success: {count} is not a repeat count: "
                        "expected at least 1, or -1 to repeat for ever"]


@pytest.mark.parametrize("count", ["1", "-1"], ids=["once", "for-ever"])
def test_repeat_count_of_one_or_minus_one_is_valid(tmp_path: Path, count: str) -> None:
    assert _problems(tmp_path, REPEAT.format(count)) == []


ABORT_TREE = ("version: 1\nroot:\n  sequence: main\n  memory: true\n  children:\n    - {skill: Move, name: go}\n"
              "abort:\n  selector: policy\n  memory: true\n  children:\n"
              "    - {skill: Move, name: back, params: {speed_mm_s: 0.3}}\n")


def test_set_reaches_a_node_of_the_abort_policy(tmp_path: Path) -> None:
    path = tmp_path / "t.yaml"
    path.write_text(ABORT_TREE)
    tree = load_tree(path, ["back.speed_mm_s=0.2", "policy.memory=false"], registry())
    assert tree.spec("back").params.speed_mm_s == pytest.approx(0.2)  # type: ignore[union-attr]
    assert tree.nodes["back"].params.speed_mm_s == pytest.approx(0.2)  # type: ignore[attr-defined]
    assert tree.spec("policy").fields.memory is False  # type: ignore[union-attr]


def test_set_out_of_range_in_the_abort_policy_names_the_abort_node(tmp_path: Path) -> None:
    assert _problems(tmp_path, ABORT_TREE, ("back.speed_mm_s=9",)) == [
        f"{tmp_path / 't.yaml'}:11:54: abort.children[0].params.speed_mm_s: 9 is above the limit 2.0 "
        "(from --set back.speed_mm_s=9)"]


def test_set_reaches_the_shipped_abort_retract() -> None:
    shipped = Path(__file__).resolve().parents[1] / "trees" / "cannulation.yaml"
    tree = load_tree(shipped, ["abort_retract.speed_mm_s=0.2"])
    assert tree.nodes["abort_retract"].params.speed_mm_s == pytest.approx(0.2)  # type: ignore[attr-defined]


def test_a_name_in_both_the_tree_and_the_abort_policy_is_refused(tmp_path: Path) -> None:
    problems = _problems(tmp_path, ABORT_TREE.replace("name: back", "name: go"))
    assert problems == [f"{tmp_path / 't.yaml'}:11:8: abort.children[0]: duplicate node name 'go' (first at "
                        f"{tmp_path / 't.yaml'}:6:8); node names must be unique across the tree and its abort "
                        "policy (one name space) (give one a 'name:')"]


def test_a_shared_name_is_refused_even_when_the_root_is_broken(tmp_path: Path) -> None:
    problems = _problems(tmp_path, ABORT_TREE.replace("sequence: main", "sequense: main")
                         .replace("name: back", "name: go"))
    assert len(problems) == 2, problems
    assert "unknown node kind 'sequense'" in problems[0] and "duplicate node name 'go'" in problems[1]


LEAF = "version: 1\nroot:\n  sequence: main\n  memory: true\n  children:\n    - skill: Move\n      name: m\n"

# (id, tree text, line, col, node path, message)
MIXED = [
    ("bool-for-float", LEAF + "      params: {speed_mm_s: true}\n", 8, 28, "root.children[0].params.speed_mm_s",
     "expected a number, got true (a boolean)"),
    ("bool-for-int", LEAF + "      params: {ticks: false}\n", 8, 23, "root.children[0].params.ticks",
     "expected a number, got false (a boolean)"),
    ("number-for-bool", LEAF + "      params: {succeed: 1}\n", 8, 25, "root.children[0].params.succeed",
     "expected true or false, got 1 (a number)"),
    ("bool-for-field", "version: 1\nroot:\n  timeout: t\n  duration_s: true\n  child: {skill: Move}\n", 4, 15,
     "root.duration_s", "expected a number, got true (a boolean)"),
    ("number-for-memory", "version: 1\nroot:\n  sequence: s\n  memory: 1\n  children: [{skill: Move}]\n", 4, 11,
     "root.memory", "expected true or false, got 1 (a number)"),
]


@pytest.mark.parametrize(("text", "line", "col", "path", "message"), [m[1:] for m in MIXED],
                         ids=[m[0] for m in MIXED])
def test_booleans_and_numbers_are_not_interchangeable(tmp_path: Path, text: str, line: int, col: int, path: str,
                                                      message: str) -> None:
    assert _problems(tmp_path, text) == [f"{tmp_path / 't.yaml'}:{line}:{col}: {path}: {message}"]


def test_a_boolean_from_set_is_refused_for_a_number(tmp_path: Path) -> None:
    problems = _problems(tmp_path, LEAF, ("m.distance_mm=true",))
    assert problems == [f"{tmp_path / 't.yaml'}:6:7: root.children[0].params.distance_mm: expected a number, "
                        "got true (a boolean) (from --set m.distance_mm=true)"]


def test_a_boolean_item_of_a_number_tuple_is_refused() -> None:
    model = create_model("Params", goal_px=(tuple[float, float] | None, None))
    where = YMap(Loc(Path("t.yaml"), 3, 5))
    items = YList(Loc(Path("t.yaml"), 4, 14))
    items.extend([True, 2.0])
    items.item_locs.extend([Loc(Path("t.yaml"), 4, 15), Loc(Path("t.yaml"), 4, 21)])
    where.set("goal_px", items, Loc(Path("t.yaml"), 4, 14))
    problems, fields = bool_number_problems(model, where, "root.params")
    assert [str(p) for p in problems] == ["t.yaml:4:15: root.params.goal_px[0]: expected a number, got true "
                                          "(a boolean)"]
    assert fields == {"goal_px"}


# (id, tree text, line, col, node path, refused characters)
BAD_NAMES = [
    ("space-and-bang", 'version: 1\nroot:\n  sequence: "Bad Name!"\n  memory: true\n  children: [{skill: Move}]\n',
     3, 13, "root.sequence", "' ', '!' not allowed"),
    ("dot", LEAF.replace("name: m", "name: a.b"), 7, 13, "root.children[0].name", "'.' not allowed (a '.' would "
                                                                                  "split --set NODE.PARAM=VALUE)"),
    ("digit-first", LEAF.replace("name: m", "name: 2nd"), 7, 13, "root.children[0].name",
     "it must start with a letter or '_'"),
]


@pytest.mark.parametrize(("text", "line", "col", "path", "words"), [b[1:] for b in BAD_NAMES],
                         ids=[b[0] for b in BAD_NAMES])
def test_a_node_name_has_only_letters_digits_underscore_and_dash(tmp_path: Path, text: str, line: int, col: int,
                                                                 path: str, words: str) -> None:
    problems = _problems(tmp_path, text)
    assert len(problems) == 1, problems
    assert problems[0].startswith(f"{tmp_path / 't.yaml'}:{line}:{col}: {path}: invalid node name ")
    assert words in problems[0]
    assert "a node name has only ASCII letters, digits, '_' and '-', starting with a letter or '_'" in problems[0]


@pytest.mark.parametrize("name", ["_x", "lower-2", "Z9_a-b"])
def test_well_formed_names_are_valid(tmp_path: Path, name: str) -> None:
    assert _problems(tmp_path, LEAF.replace("name: m", f"name: {name}")) == []


def test_an_unknown_root_kind_still_reports_the_problems_below_it(tmp_path: Path) -> None:
    problems = _problems(tmp_path, "version: 1\nroot:\n  sequense: main\n  memory: true\n  children:\n"
                                   "    - skill: Mvoe\n    - skill: Move\n      params: {speed_mm_s: 9}\n"
                                   "    - inverter: inv\n      child: {condition: Flg}\n")
    where = tmp_path / "t.yaml"
    assert problems == [
        f"{where}:3:3: root: unknown node kind 'sequense'; did you mean 'sequence'?",
        f"{where}:6:14: root.children[0].skill: unknown skill 'Mvoe'; did you mean 'Move'?",
        f"{where}:8:28: root.children[1].params.speed_mm_s: 9 is above the limit 2.0",
        f"{where}:10:26: root.children[2].child.condition: unknown condition 'Flg'; did you mean 'Flag'?",
    ]


def test_two_kind_keys_still_report_the_problems_below(tmp_path: Path) -> None:
    problems = _problems(tmp_path, "version: 1\nroot:\n  sequence: a\n  selector: b\n  memory: true\n"
                                   "  children: [{skill: Mvoe}]\n")
    assert len(problems) == 2 and "exactly one kind key" in problems[0] and "'Mvoe'" in problems[1], problems


def test_an_undefined_include_parameter_is_reported_once(tmp_path: Path) -> None:
    (tmp_path / "sub.yaml").write_text("version: 1\nparams: {x: 1}\nroot:\n  skill: Move\n"
                                       "  params: {speed_mm_s: '${hold}'}\n")
    problems = _problems(tmp_path, "version: 1\nroot:\n  sequence: m\n  memory: true\n  children:\n"
                                   "    - include: sub.yaml\n")
    assert problems == [f"{tmp_path / 'sub.yaml'}:5:24: root.children[0]<sub.yaml>.params.speed_mm_s: "
                        "undefined substitution ${hold} (declare it under the file's params:)"]


@pytest.mark.parametrize(("where", "value"), [
    ("name", '"${side}_move"'), ("selected", '["${side}"]'), ("skill", '"${kind}"'), ("children", '"${kids}"'),
], ids=["name", "selected", "skill", "children"])
def test_an_undefined_substitution_is_the_only_problem_wherever_it_is(tmp_path: Path, where: str,
                                                                      value: str) -> None:
    node = {"name": f"sequence: s\n  memory: true\n  children:\n    - {{skill: Move, name: {value}}}\n",
            "selected": f"parallel: p\n  policy: success_on_selected\n  selected: {value}\n  children:\n"
                        "    - {skill: Move, name: m}\n",
            "skill": f"sequence: s\n  memory: true\n  children:\n    - {{skill: {value}}}\n",
            "children": f"sequence: s\n  memory: true\n  children: {value}\n"}[where]
    problems = _problems(tmp_path, f"version: 1\nparams: {{x: 1}}\nroot:\n  {node}")
    assert len(problems) == 1 and "undefined substitution" in problems[0], problems


QUOTED = ("version: 1\nroot:\n  sequence: main\n  memory: {memory}\n  children:\n    - skill: Move\n      name: m\n"
          "      params:\n        speed_mm_s: {speed}\n")


@pytest.mark.parametrize(("memory", "speed", "words"), [
    ('"off"', "0.2", ["4:11: root.memory: expected true or false, got 'off' (text: write it without quotes)"]),
    ("true", '"0.2"', ["9:21: root.children[0].params.speed_mm_s: expected a number, got '0.2' (text: write it "
                       "without quotes)"]),
    ("'no'", "'1'", ["root.memory: expected true or false, got 'no'", "speed_mm_s: expected a number, got '1'"]),
], ids=["bool-field", "number-param", "both"])
def test_quoted_text_is_not_read_as_a_boolean_or_a_number(tmp_path: Path, memory: str, speed: str,
                                                          words: list[str]) -> None:
    problems = _problems(tmp_path, QUOTED.format(memory=memory, speed=speed))
    assert len(problems) == len(words), problems
    for problem, word in zip(problems, words, strict=True):
        assert word in problem, problem


def test_unquoted_values_and_text_parameters_still_load(tmp_path: Path) -> None:
    assert _problems(tmp_path, QUOTED.format(memory="false", speed="0.2")) == []


PARALLEL = ("version: 1\nroot:\n  parallel: both\n  policy: success_on_selected\n  selected: [a]\n  children:\n"
            "    - {skill: Move, name: a}\n    - {skill: Move, name: b}\n")


@pytest.mark.parametrize(("override", "words"), [
    ("both.selected=[nope]", "'nope' is not a child of 'both'"),
    ("both.selected=[]", "policy success_on_selected needs 'selected'"),
    ("both.policy=success_on_all", "'selected' is only used with policy success_on_selected"),
], ids=["unknown-child", "empty", "policy-without-selected"])
def test_a_parallel_problem_an_override_made_says_so(tmp_path: Path, override: str, words: str) -> None:
    [problem] = _problems(tmp_path, PARALLEL, (override,))
    assert words in problem and problem.endswith(f"(from --set {override})"), problem


def test_one_file_included_twice_is_one_problem_naming_both_includes(tmp_path: Path) -> None:
    (tmp_path / "part.yaml").write_text("version: 1\nroot:\n  sequence: part\n  memory: true\n  children:\n"
                                        "    - {skill: Move, name: a}\n    - {skill: Move, name: b}\n")
    text = ("version: 1\nroot:\n  sequence: twice\n  memory: true\n  children:\n"
            "    - {include: part.yaml, name: first}\n    - {include: part.yaml, name: second}\n")
    [problem] = _problems(tmp_path, text)
    assert "root.children[1]<part.yaml>: the file included at root.children[0]<part.yaml> is included again" \
        in problem
    assert "2 node name(s) ('a', 'b')" in problem and "${...} parameter" in problem
