"""Tree files a researcher may plausibly write, each read as they meant it or refused once, at its place:
YAML 1.2 floats, control characters, bad include targets, aliases and merge keys, odd names, a
`synchronise` that would be dropped, a non-finite goal, a malformed `params:` under `--set`, include
fan-outs, and `show --dot` to a bad path. Each case was found by a review (session 17) and failed before."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from rvc_bt.cli import main
from rvc_bt.commands.run import _recording_path
from rvc_bt.tree import check_tree, load_tree
from rvc_bt.tree.include import MAX_INCLUDES
from rvc_bt.tree.source import parse_scalar

HEAD = "version: 1\nroot:\n  sequence: s\n  memory: true\n  children:\n"


def _write(tmp_path: Path, text: str, name: str = "t.yaml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _messages(path: Path, overrides: tuple[str, ...] = ()) -> list[str]:
    return [str(p) for p in check_tree(path, overrides).problems]


@pytest.mark.parametrize(("text", "value"), [("5e-2", 0.05), ("1.0e1", 10.0), ("2e1", 20.0), ("-1E-3", -0.001),
                                             ("1.5", 1.5), (".5", 0.5), ("30", 30), (".inf", float("inf"))])
def test_yaml_1_2_floats_are_numbers(text: str, value: float) -> None:
    assert parse_scalar(text) == value
    assert type(parse_scalar(text)) is type(value)


def test_scientific_notation_loads_in_files_and_in_set(tmp_path: Path) -> None:
    path = _write(tmp_path, HEAD + "    - skill: LowerUntilContact\n      name: lower\n"
                                  "      params: {speed_mm_s: 5e-2}\n"
                                  "    - timeout: t\n      duration_s: 2e1\n      child: {skill: Hold}\n")
    tree = load_tree(path)
    assert tree.spec("lower").params.speed_mm_s == pytest.approx(0.05)
    tree = load_tree(path, ["lower.speed_mm_s=4e-2"])
    assert tree.spec("lower").params.speed_mm_s == pytest.approx(0.04)


@pytest.mark.parametrize(("char", "code"), [("\x07", "#x0007"), ("\x00", "#x0000")])
def test_a_control_character_is_a_problem_at_its_place(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                       char: str, code: str) -> None:
    path = _write(tmp_path, f"version: 1\nroot:\n  skill: Hold\n  name: \"a{char}b\"\n")
    assert main(["validate", str(path)]) == 2
    out = capsys.readouterr().out
    assert f"{path}:4:11: unacceptable character {code}" in out


def test_a_control_character_in_an_included_file_is_a_problem(tmp_path: Path) -> None:
    _write(tmp_path, "version: 1\nroot: {skill: Hold}\n\x00\n", "sub.yaml")
    path = _write(tmp_path, HEAD + "    - include: sub.yaml\n")
    messages = _messages(path)
    assert len(messages) == 1 and "unacceptable character #x0000" in messages[0], messages
    assert "included from" in messages[0]


@pytest.mark.parametrize("target", ["5", '""', ""])
def test_an_include_that_names_no_file_is_one_problem(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                      target: str) -> None:
    path = _write(tmp_path, HEAD + f"    - include: {target}\n")
    assert main(["validate", str(path)]) == 2
    out = capsys.readouterr().out
    assert "include: expected a file path" in out
    assert out.count(str(path)) == 1, out


def test_a_repeated_alias_is_a_duplicate_name_at_the_alias(tmp_path: Path) -> None:
    path = _write(tmp_path, HEAD + "    - &h {skill: Hold, name: h}\n    - *h\n")
    messages = _messages(path)
    assert len(messages) == 1, messages
    assert f"{path}:7:7:" in messages[0] and "duplicate node name 'h'" in messages[0]
    assert "included again" not in messages[0]


def test_an_explicit_key_overrides_a_merged_one(tmp_path: Path) -> None:
    path = _write(tmp_path, HEAD + "    - &base {skill: Hold, name: h1, params: {duration_s: 1.0}}\n"
                                  "    - <<: *base\n      name: h2\n")
    tree = load_tree(path)
    assert tree.spec("h2").params.duration_s == 1.0
    assert [c.name for c in tree.specs.children] == ["h1", "h2"]


def test_a_key_written_twice_beside_a_merge_is_still_a_duplicate(tmp_path: Path) -> None:
    path = _write(tmp_path, HEAD + "    - &base {skill: Hold, name: h1}\n"
                                  "    - <<: *base\n      name: h2\n      name: h3\n")
    assert any("duplicate key 'name'" in m for m in _messages(path))


def test_invalid_leaf_names_give_no_false_duplicate(tmp_path: Path) -> None:
    path = _write(tmp_path, HEAD + "    - skill: Hold\n      name: 5\n    - skill: Hold\n      name: 6\n")
    messages = _messages(path)
    assert len(messages) == 2, messages
    assert all("expected a non-empty node name" in m for m in messages)


def test_synchronise_with_success_on_one_is_refused(tmp_path: Path) -> None:
    path = _write(tmp_path, "version: 1\nroot:\n  parallel: p\n  policy: success_on_one\n  synchronise: true\n"
                            "  children: [{skill: Hold, name: a}, {skill: Hold, name: b}]\n")
    messages = _messages(path)
    assert len(messages) == 1 and "'synchronise' is only used with" in messages[0], messages
    ok = path.read_text().replace("success_on_one", "success_on_all")
    assert _messages(_write(tmp_path, ok, "ok.yaml")) == []


@pytest.mark.parametrize("goal", ["[.nan, 100]", "[100, .inf]"])
def test_a_non_finite_goal_pixel_is_refused(tmp_path: Path, goal: str) -> None:
    path = _write(tmp_path, HEAD + f"    - skill: WaitForGoal\n      params: {{goal_px: {goal}}}\n")
    messages = _messages(path)
    assert len(messages) == 1 and "input should be a finite number" in messages[0], messages


def test_set_does_not_repair_a_malformed_params(tmp_path: Path) -> None:
    path = _write(tmp_path, HEAD + "    - skill: Hold\n      name: h\n      params: [duration_s, 5]\n")
    for overrides in ((), ("h.duration_s=3",)):
        messages = _messages(path, overrides)
        assert len(messages) == 1 and "expected a mapping of parameters" in messages[0], (overrides, messages)


def test_a_substitution_name_must_be_an_identifier_and_is_reported_once(tmp_path: Path) -> None:
    path = _write(tmp_path, "version: 1\nparams: {hold-s: 2.0}\n" + HEAD[len("version: 1\n"):]
                  + "    - skill: Hold\n      params: {duration_s: \"${hold-s}\"}\n")
    messages = _messages(path)
    assert len(messages) == 1, messages
    assert "invalid substitution name 'hold-s'" in messages[0] and ":2:" in messages[0]


@pytest.mark.parametrize("name", ["/tmp/elsewhere/x", "../../outside", ".hidden", "a\x1bb"])
def test_a_tree_name_holds_no_path(tmp_path: Path, name: str) -> None:
    path = _write(tmp_path, f"version: 1\nname: {name!r}\nroot: {{skill: Hold}}\n".replace("'", '"'))
    messages = _messages(path)
    assert len(messages) == 1 and "invalid tree name" in messages[0], messages


def test_a_display_name_with_spaces_loads_and_records_under_a_safe_file_name(tmp_path: Path) -> None:
    path = _write(tmp_path, "version: 1\nname: RVC cannulation v2\nroot: {skill: Hold}\n")
    tree = load_tree(path)
    assert tree.name == "RVC cannulation v2"
    target = _recording_path(argparse.Namespace(no_record=False, record=None), tree.name, 3)
    assert target is not None and target.parent == Path("recordings")
    assert target.name.startswith("RVC_cannulation_v2_seed3_")


def test_an_include_fan_out_is_refused_quickly(tmp_path: Path) -> None:
    levels = 14  # 2^13 loads of the last file if nothing stops it (44 s before the limit)
    for i in range(levels):
        if i < levels - 1:
            text = (f"version: 1\nparams: {{p: x}}\nroot:\n  sequence: \"s{i}_${{p}}\"\n  memory: true\n  children:\n"
                    f"    - {{include: f{i + 1}.yaml, params: {{p: \"${{p}}a\"}}}}\n"
                    f"    - {{include: f{i + 1}.yaml, params: {{p: \"${{p}}b\"}}}}\n")
        else:
            text = "version: 1\nparams: {p: x}\nroot: {skill: Hold, name: \"h_${p}\"}\n"
        _write(tmp_path, text, f"f{i}.yaml")
    messages = _messages(tmp_path / "f0.yaml")  # stops after MAX_INCLUDES loads (~2 s here; ~1 h before)
    assert any(f"more than {MAX_INCLUDES} included files" in m for m in messages), messages[:3]


def test_show_dot_to_a_folder_is_a_usage_error_before_drawing(tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    tree = Path(__file__).resolve().parents[1] / "trees" / "cannulation.yaml"
    assert main(["show", str(tree), "--dot", str(tmp_path)]) == 2
    captured = capsys.readouterr()
    assert "--dot" in captured.err and "is a folder" in captured.err
    assert captured.out == ""
    out = tmp_path / "new" / "deeper" / "t.dot"
    assert main(["show", str(tree), "--dot", str(out)]) == 0
    assert out.read_text().startswith("digraph")
