"""Viewers learn how a trial ended and why an abort policy runs: the last snapshot carries "ended", an abort
policy's snapshots carry "after" (the main tree as halted, with why), and the halted tree keeps the statuses
it had (a stop resets a running tree's to INVALID). Real py_trees, RobotLink, SnapshotStream and Executive;
the device link and the publisher are small fakes; `render_snapshot` is what `watch` and `replay` print."""

from __future__ import annotations

from typing import Any

import py_trees
from executive_fakes import N_JOINTS, Commands, Link, Status, Step

from rvc_bt.executive.robot_link import RobotLink
from rvc_bt.executive.runner import Executive
from rvc_bt.executive.snapshot import SnapshotStream
from rvc_bt.executive.snapshot_view import render_snapshot


def _run(main_end: Status | None, lost_after: int | None = None, max_duration_s: float = 10.0,
         abort: bool = True) -> list[dict[str, Any]]:
    published: list[dict[str, Any]] = []
    robot = RobotLink(Commands(), N_JOINTS)  # type: ignore[arg-type]
    root = py_trees.composites.Sequence("procedure", memory=True,
                                        children=[Step("navigate", 2, Status.SUCCESS), Step("lower", 3, main_end)])
    abort_root = Step("abort_retract", 2, Status.SUCCESS) if abort else None
    snapshots = SnapshotStream(root, published.append, "t1", "test")
    executive = Executive(root, Link(lost_after), robot, lambda _f, _s: None, snapshots, dict,  # type: ignore[arg-type]
                          frame_rate_hz=30.0, abort_root=abort_root)
    executive.run(max_duration_s=max_duration_s)
    return published


def _status(nodes: list[dict[str, Any]], name: str) -> str:
    return next(n["status"] for n in nodes if n["name"] == name)


def test_a_failure_sends_the_halted_tree_with_every_abort_snapshot_and_ends_with_the_outcome() -> None:
    published = _run(Status.FAILURE)
    abort = [s for s in published if s["phase"] == "abort"]
    assert abort, "the abort policy published nothing"
    for snapshot in abort:
        assert snapshot["after"]["status"] == "failure"
        assert snapshot["after"]["reason"] == "lower: no contact"
        assert _status(snapshot["after"]["nodes"], "lower") == "FAILURE"
    assert all("ended" not in s for s in published[:-1])
    last = published[-1]
    assert last["phase"] == "abort" and _status(last["nodes"], "abort_retract") == "SUCCESS"
    assert last["ended"]["status"] == "failure"
    assert last["ended"]["reason"] == "lower: no contact; abort policy: completed"


def test_a_timeout_keeps_the_running_nodes_in_the_halted_tree() -> None:
    """The stop sets a running tree's statuses to INVALID; viewers must see where it was instead."""
    published = _run(None, max_duration_s=0.1)
    halted = next(s for s in published if s["phase"] == "abort")["after"]
    assert halted["status"] == "timeout"
    assert _status(halted["nodes"], "lower") == "RUNNING"
    assert _status(halted["nodes"], "navigate") == "SUCCESS"
    last_main = [s for s in published if s["phase"] == "main"][-1]
    assert _status(last_main["nodes"], "lower") == "RUNNING"  # not the INVALID of the stopped tree
    assert published[-1]["ended"]["status"] == "timeout"


def test_a_lost_device_still_ends_the_trial_for_viewers() -> None:
    published = _run(None, lost_after=4)
    last = published[-1]
    assert last["phase"] == "main"
    assert last["ended"] == {"status": "device_lost", "reason": "no robot_state within 5 s"}
    assert _status(last["nodes"], "lower") == "RUNNING"
    assert not [s for s in published if s["phase"] == "abort"]  # no device: no policy to run


def test_a_success_ends_with_the_succeeded_tree() -> None:
    published = _run(Status.SUCCESS, abort=False)
    last = published[-1]
    assert last["ended"] == {"status": "success", "reason": "the tree succeeded"}
    assert _status(last["nodes"], "procedure") == "SUCCESS"


def test_watch_and_replay_print_the_outcome_and_the_halted_tree() -> None:
    published = _run(Status.FAILURE)
    text = render_snapshot(next(s for s in published if s["phase"] == "abort"))
    assert "ABORT POLICY — after failure: lower: no contact" in text
    assert "main tree when halted:" in text
    assert "    ✕ lower [Step] — no contact" in text.split("main tree when halted:")[1]
    final = render_snapshot(published[-1])
    assert "TRIAL ENDED: failure — lower: no contact; abort policy: completed" in final.splitlines()[1]


def test_malformed_outcome_fields_are_ignored() -> None:
    base = {"tree": "t", "nodes": [{"id": "1", "name": "root", "status": "RUNNING", "parent": None}]}
    for ended, after in (("done", 3), ({"status": 1}, {"status": "failure", "nodes": "x"}), (None, [])):
        text = render_snapshot({**base, "phase": "abort", "ended": ended, "after": after})
        assert "* root" in text
        assert "TRIAL ENDED" not in text
    text = render_snapshot({**base, "phase": "abort", "after": {"status": "failure", "nodes": "x"}})
    assert "ABORT POLICY — after failure" in text
    assert "(malformed snapshot: 'nodes' is a str, expected a list)" in text
