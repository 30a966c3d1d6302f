"""Malformed tree snapshots: `render_snapshot` skips bad nodes, says `(malformed snapshot: <reason>)` when
nothing is usable, and never raises; `rvc-bt watch` prints such a snapshot over real Zenoh and exits 0."""

from __future__ import annotations

import argparse
import threading
from typing import Any

import pytest
from zenoh_util import loopback_endpoint

from rvc_bt.commands import watch
from rvc_bt.executive.snapshot_view import render_snapshot
from rvc_bt.transport.bus import TypedPublisher
from rvc_bt.transport.codec import JsonMessage
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, open_session


def _good() -> dict[str, Any]:
    return {"tree": "demo", "trial_id": "t1", "tick": 7, "stamp_s": 1.234, "entries": {"b": 2, "a": 1},
            "nodes": [
                {"id": "1", "name": "main", "type": "Sequence", "status": "RUNNING", "parent": None,
                 "children": ["2", "3"]},
                {"id": "2", "name": "wait", "type": "WaitForGoal", "status": "SUCCESS", "parent": "1",
                 "children": [], "message": "goal set"},
                {"id": "3", "name": "move", "type": "Move", "status": "RUNNING", "parent": "1", "children": []},
            ]}


HEADER = "demo  trial t1  tick 7  t=1.23 s"
GOOD_TEXT = f"{HEADER}\n* main [Sequence]\n    ✔ wait [WaitForGoal] — goal set\n    * move [Move]\nentries: a=1, b=2"


def test_a_good_snapshot_renders_as_before() -> None:
    assert render_snapshot(_good()) == GOOD_TEXT
    assert render_snapshot(_good(), colour=True) == (
        f"{HEADER}\n\x1b[33m* main [Sequence]\x1b[0m\n\x1b[32m    ✔ wait [WaitForGoal] — goal set\x1b[0m\n"
        "\x1b[33m    * move [Move]\x1b[0m\nentries: a=1, b=2")


def _with(**changes: Any) -> dict[str, Any]:
    return {**_good(), **changes}


# (id, snapshot, the "(malformed snapshot: ...)" reason)
UNUSABLE = [
    ("nodes_str", _with(nodes="oops"), "'nodes' is a str, expected a list"),
    ("nodes_dict", _with(nodes={"id": "1"}), "'nodes' is a dict, expected a list"),
    ("nodes_missing", {k: v for k, v in _good().items() if k != "nodes"}, "no 'nodes'"),
    ("nodes_empty", _with(nodes=[]), "'nodes' is empty"),
    ("no_ids", _with(nodes=[{"name": "main"}, {"name": "x", "parent": None}]),
     "none of the 2 node(s) has an 'id' and a 'name'"),
    ("no_names", _with(nodes=[{"id": "1", "parent": None}]), "none of the 1 node(s) has an 'id' and a 'name'"),
    ("not_objects", _with(nodes=[1, "two", None, ["3"]]), "none of the 4 node(s) has an 'id' and a 'name'"),
    ("unhashable_id", _with(nodes=[{"id": ["1"], "name": "main", "parent": None}]),
     "none of the 1 node(s) has an 'id' and a 'name'"),
    ("no_root", _with(nodes=[{"id": "1", "name": "a", "parent": "2"}, {"id": "2", "name": "b", "parent": "1"}]),
     "no node has parent null, so there is no root to draw"),
]


@pytest.mark.parametrize(("snapshot", "reason"), [c[1:] for c in UNUSABLE], ids=[c[0] for c in UNUSABLE])
def test_an_unusable_snapshot_says_why_under_its_header(snapshot: dict[str, Any], reason: str) -> None:
    text = render_snapshot(snapshot)
    assert text.splitlines()[:2] == [HEADER, f"(malformed snapshot: {reason})"], text


def test_malformed_nodes_are_skipped_and_the_rest_drawn() -> None:
    good = _good()
    nodes = [{"name": "no id", "parent": None}, {"id": "9", "parent": None}, 7, *good["nodes"]]
    nodes[3] = {**nodes[3], "children": ["2", ["bad"], {"x": 1}, "missing", "3"]}
    text = render_snapshot({**good, "nodes": nodes})
    assert text == GOOD_TEXT


def test_bad_field_types_fall_back_instead_of_raising() -> None:
    nodes = [{"id": "1", "name": "main", "parent": None, "children": "2", "status": ["x"]},
             {"id": "2", "name": "kid", "parent": "1"}]
    text = render_snapshot({"stamp_s": "soon", "entries": ["a"], "nodes": nodes})
    assert text == "?  trial ?  tick 0  t=? s\n? main []"


def test_a_child_cycle_is_drawn_once_not_forever() -> None:
    nodes = [{"id": "1", "name": "a", "parent": None, "children": ["2"]},
             {"id": "2", "name": "b", "parent": "1", "children": ["1", "2"]}]
    assert render_snapshot({"nodes": nodes}).splitlines()[1:] == ["- a []", "    - b []"]


def test_a_deep_chain_renders_without_recursion() -> None:
    depth = 5000
    nodes = [{"id": str(i), "name": f"n{i}", "parent": str(i - 1) if i else None, "children": [str(i + 1)]}
             for i in range(depth)]
    lines = render_snapshot({"nodes": nodes}).splitlines()
    assert len(lines) == depth + 1 and lines[-1] == f"{'    ' * (depth - 1)}- n{depth - 1} []"


@pytest.mark.parametrize("snapshot", [None, [1, 2], "snapshot"], ids=["none", "list", "str"])
def test_a_snapshot_that_is_not_an_object_is_one_line(snapshot: Any) -> None:
    assert render_snapshot(snapshot) == f"(malformed snapshot: a {type(snapshot).__name__}, expected a JSON object)"


def test_watch_keeps_a_renderer_fault_to_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(snapshot: Any, colour: bool = False) -> str:
        raise ValueError("boom")

    monkeypatch.setattr(watch, "render_snapshot", broken)
    assert watch._render(_good(), colour=False) == "(malformed snapshot: cannot render it: ValueError: boom)"


@pytest.mark.parametrize(("data", "expected"), [
    ({"tree": "demo", "nodes": "oops"}, "(malformed snapshot: 'nodes' is a str, expected a list)"),
    ({"tree": "demo", "nodes": [{"name": "no id", "parent": None}]}, "(malformed snapshot: none of the 1 node"),
    (_good(), "    ✔ wait [WaitForGoal] — goal set"),
], ids=["nodes-not-a-list", "node-without-id", "good"])
def test_watch_over_zenoh_prints_a_malformed_snapshot_and_exits_0(capsys: pytest.CaptureFixture[str],
                                                                   data: dict[str, Any], expected: str) -> None:
    endpoint, ns = loopback_endpoint(), "watchinput"
    session = open_session(TransportConfig(listen=(endpoint,), ns=ns))
    stop = threading.Event()
    publisher = TypedPublisher(session, Keys(ns).bt_snapshot)

    def publish() -> None:
        while not stop.wait(0.05):
            publisher.put(JsonMessage("snapshot", data))

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        parser = argparse.ArgumentParser()
        watch.add_arguments(parser)
        args = parser.parse_args(["--connect", endpoint, "--ns", ns, "--once", "--plain", "--timeout", "20"])
        assert watch.run(args) == 0
    finally:
        stop.set()
        thread.join(timeout=5)
        session.close()
    assert expected in capsys.readouterr().out


def test_watch_with_nothing_to_watch_says_so_and_exits_1(capsys: pytest.CaptureFixture[str]) -> None:
    from rvc_bt.cli import main

    assert main(["watch", "--timeout", "0.5", "--plain"]) == 1
    err = capsys.readouterr().err
    assert "no tree snapshot on rvc/bt/snapshot within 0.5 s (no --connect endpoint given)" in err
