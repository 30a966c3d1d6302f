"""Decorator, composite and guard semantics of loaded trees, ticked with real py_trees (no mocks)."""

from __future__ import annotations

import time
from pathlib import Path

import py_trees
import pytest
from py_trees.common import Status
from test_tree_fakes import FakeContext, Move, ctx, registry

from rvc_bt.tree import ConditionEternalGuard, Guard, LoadedTree, load_tree


def load(tmp_path: Path, root: str, context: FakeContext | None = None) -> tuple[LoadedTree,
                                                                              py_trees.trees.BehaviourTree]:
    path = tmp_path / "t.yaml"
    path.write_text("version: 1\nroot:\n" + "".join(f"  {line}\n" for line in root.strip().splitlines()))
    tree = load_tree(path, registry=registry())
    bt = py_trees.trees.BehaviourTree(tree.root)
    bt.setup(context=context if context is not None else ctx())
    return tree, bt


def statuses(bt: py_trees.trees.BehaviourTree, n: int) -> list[Status]:
    out = []
    for _ in range(n):
        bt.tick()
        out.append(bt.root.status)
    return out


def test_timeout_fails_and_halts_the_running_child(tmp_path: Path) -> None:
    context = ctx()
    tree, bt = load(tmp_path, "timeout: limit\nduration_s: 0.05\nchild: {skill: Stay, name: forever}", context)
    assert statuses(bt, 1) == [Status.RUNNING]
    time.sleep(0.07)
    bt.tick()
    child = tree.nodes["forever"]
    assert bt.root.status == Status.FAILURE
    assert child.status == Status.INVALID
    assert isinstance(child, Move) and child.ended == [Status.INVALID]
    assert context.robot.stops == ["forever: halted"]  # the skill base commands zero velocity


def test_retry_reruns_a_failing_child_num_failures_times(tmp_path: Path) -> None:
    tree, bt = load(tmp_path, "retry: again\nnum_failures: 3\nchild: {skill: Move, params: {ticks: 1, succeed: false}}")
    assert statuses(bt, 3) == [Status.RUNNING, Status.RUNNING, Status.FAILURE]
    move = tree.nodes["move"]
    assert isinstance(move, Move) and move.starts == 3


def test_repeat_needs_num_success_successes(tmp_path: Path) -> None:
    tree, bt = load(tmp_path, "repeat: twice\nnum_success: 2\nchild: {skill: Move, params: {ticks: 1}}")
    assert statuses(bt, 2) == [Status.RUNNING, Status.SUCCESS]
    move = tree.nodes["move"]
    assert isinstance(move, Move) and move.starts == 2


def test_one_shot_latches_after_completion(tmp_path: Path) -> None:
    tree, bt = load(tmp_path, "one_shot: once\npolicy: on_completion\n"
                              "child: {skill: Move, params: {ticks: 1, succeed: false}}")
    assert statuses(bt, 3) == [Status.FAILURE] * 3
    move = tree.nodes["move"]
    assert isinstance(move, Move) and move.starts == 1  # not re-entered


def test_one_shot_on_successful_completion_reruns_failures(tmp_path: Path) -> None:
    tree, bt = load(tmp_path, "one_shot: once\nchild: {skill: Move, params: {ticks: 1, succeed: false}}")
    statuses(bt, 3)
    move = tree.nodes["move"]
    assert isinstance(move, Move) and move.starts == 3


@pytest.mark.parametrize(("kind", "child", "expected"), [
    ("inverter", "succeed: true", Status.FAILURE),
    ("inverter", "succeed: false", Status.SUCCESS),
    ("success_is_failure", "succeed: true", Status.FAILURE),
    ("failure_is_success", "succeed: false", Status.SUCCESS),
    ("failure_is_running", "succeed: false", Status.RUNNING),
    ("success_is_running", "succeed: true", Status.RUNNING),
    ("running_is_failure", "ticks: 5", Status.FAILURE),
    ("running_is_success", "ticks: 5", Status.SUCCESS),
], ids=lambda v: v if isinstance(v, str) else v.name)
def test_status_mappers(tmp_path: Path, kind: str, child: str, expected: Status) -> None:
    params = child if "ticks" in child else f"ticks: 1, {child}"
    _, bt = load(tmp_path, f"{kind}: mapped\nchild: {{skill: Move, params: {{{params}}}}}")
    assert statuses(bt, 1) == [expected]


GUARDED = """\
{kind}: safe
while:
  - condition: RobotOK
  - condition: Flag
    name: fresh
    params: {{key: fresh}}
child: {{skill: Stay, name: navigate}}
"""


@pytest.mark.parametrize("kind", ["guard", "eternal_guard"])
def test_guard_halts_the_running_child_in_the_same_tick(tmp_path: Path, kind: str) -> None:
    context = ctx(fresh=True)
    tree, bt = load(tmp_path, GUARDED.format(kind=kind), context)
    guard = tree.nodes["safe"]
    assert isinstance(guard, Guard if kind == "guard" else ConditionEternalGuard)
    child = tree.nodes["navigate"]
    assert isinstance(child, Move)
    assert statuses(bt, 2) == [Status.RUNNING, Status.RUNNING]
    assert child.status == Status.RUNNING and child.count == 2
    context.flags["fresh"] = False
    bt.tick()
    assert guard.status == Status.FAILURE
    assert child.status == Status.INVALID
    assert child.count == 2  # not ticked again once the condition failed
    assert child.ended == [Status.INVALID]
    assert context.robot.stops == ["navigate: halted"]
    assert guard.failed_condition is tree.nodes["fresh"]
    assert guard.feedback_message == "condition 'fresh' is FAILURE: fresh=down"  # which, and why (both kinds)


def test_guard_checks_conditions_before_the_first_tick_and_restarts_after_recovery(tmp_path: Path) -> None:
    context = ctx(fresh=False)
    tree, bt = load(tmp_path, GUARDED.format(kind="guard"), context)
    child = tree.nodes["navigate"]
    assert isinstance(child, Move)
    assert statuses(bt, 1) == [Status.FAILURE]
    assert child.starts == 0 and child.status == Status.INVALID
    context.flags["fresh"] = True
    assert statuses(bt, 1) == [Status.RUNNING]
    assert child.starts == 1


def test_guard_reflects_its_child_when_conditions_hold(tmp_path: Path) -> None:
    text = "guard: safe\nwhile: [{condition: RobotOK}]\nchild: {skill: Move, params: {ticks: 2}}"
    tree, bt = load(tmp_path, text)
    assert statuses(bt, 2) == [Status.RUNNING, Status.SUCCESS]
    assert tree.nodes["safe"].children[0] is tree.nodes["robot_ok"]  # conditions are visible children


def test_guard_halt_inside_a_sequence_fails_the_sequence(tmp_path: Path) -> None:
    context = ctx(fresh=True)
    text = ("sequence: main\nmemory: true\nchildren:\n  - skill: Move\n    name: first\n    params: {ticks: 1}\n"
            + "".join(f"  {'- ' if i == 0 else '  '}{line}\n"
                      for i, line in enumerate(GUARDED.format(kind="guard").splitlines())))
    tree, bt = load(tmp_path, text, context)
    assert statuses(bt, 2) == [Status.RUNNING, Status.RUNNING]
    context.flags["fresh"] = False
    assert statuses(bt, 1) == [Status.FAILURE]
    assert tree.nodes["navigate"].status == Status.INVALID


def test_parallel_success_on_selected(tmp_path: Path) -> None:
    tree, bt = load(tmp_path, "parallel: watch\npolicy: success_on_selected\nselected: [hold]\nchildren:\n"
                              "  - {skill: Move, name: hold, params: {ticks: 2}}\n  - {skill: Stay, name: idle}")
    assert statuses(bt, 2) == [Status.RUNNING, Status.SUCCESS]
    assert tree.nodes["idle"].status == Status.INVALID  # the still-running sibling is halted


def test_sequence_without_memory_rechecks_earlier_children(tmp_path: Path) -> None:
    context = ctx(fresh=True)
    tree, bt = load(tmp_path, "sequence: main\nmemory: false\nchildren:\n"
                              "  - {condition: Flag, params: {key: fresh}}\n  - {skill: Stay}", context)
    assert statuses(bt, 2) == [Status.RUNNING, Status.RUNNING]
    context.flags["fresh"] = False
    assert statuses(bt, 1) == [Status.FAILURE]
    assert tree.nodes["stay"].status == Status.INVALID
