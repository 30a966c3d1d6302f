"""The console page in Debian's headless Chromium (Playwright, `tests/browser/console_check.mjs page`) against
an in-process console server fed directly (no Zenoh, no trial): the page finishes loading and shows the
newest frame although no further frame comes; the goal line follows the tree's `goal_px`; entries keep
their precision and units; an abort shows what failed (`after`) beside the abort policy; the trial's end
(`ended`) replaces RUNNING; old snapshots render as before and malformed ones never raise in the page.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from browser_env import BROWSER_DIR, browser_missing

from rvc_bt.console.http_server import ConsoleServer
from rvc_bt.console.state import ConsoleState
from rvc_bt.transport.codec import Frame

ROOT = Path(__file__).resolve().parents[1]


pytestmark = pytest.mark.skipif(bool(browser_missing()), reason=browser_missing() or "browser present")


def _frame(seq: int, width: int = 640, height: int = 480) -> Frame:
    """A smooth image with structure (so a screenshot shows it was drawn)."""
    v, u = np.mgrid[0:height, 0:width]
    red = 120 + 60 * np.sin(u / 37.0) * np.cos(v / 23.0)
    image = np.stack([40 + 0 * u, 60 + 0.1 * v, red], axis=-1).clip(0, 255).astype(np.uint8)
    return Frame(seq=seq, stamp_s=seq / 30, width=width, height=height, encoding="bgr8", px_per_mm=136.33,
                 image=image)


def _node(node_id: str, name: str, status: str, parent: str | None, children: tuple[str, ...] = (),
          message: str = "", kind: str = "Sequence") -> dict[str, Any]:
    return {"id": node_id, "name": name, "type": kind, "kind": "composite", "status": status,
            "message": message, "parent": parent, "children": list(children)}


MAIN_HALTED = [
    _node("m0", "cannulation", "FAILURE", None, ("m1", "m2", "m3")),
    _node("m1", "navigate", "SUCCESS", "m0", kind="NavigateToGoal"),
    _node("m2", "insert", "FAILURE", "m0", message="RobotOK: robot e-stopped", kind="Insert"),
    _node("m3", "hold", "INVALID", "m0", kind="Hold"),
]
ABORT_TREE = [
    _node("a0", "abort_policy", "SUCCESS", None, ("a1",), kind="Selector"),
    _node("a1", "retract", "SUCCESS", "a0", message="retracted 300 µm", kind="Retract"),
]
ENTRIES = {
    "goal_px": [396, 233],
    "contact_tip_m": [0.0012346, -0.0000042, 0.0003],
    "insertion_depth_m": 0.0000425,
    "navigated_stamp_s": 12.3456,
    "ncc_drop": 0.01234,
    "p_puncture": 0.5,
    "tip_px": [396.27, 233.91],
    "rcm_error_um": 3.14159,
    "tiny": 1.5e-6,
    "mpc_status": "ok",
    "contact_detected": True,
    "nav_rejected_frames": 3,
    "tip_confidence": None,
}
HALTED_AFTER = {"status": "failure", "reason": "insert: RobotOK: robot e-stopped", "nodes": MAIN_HALTED}


def _snapshot(**fields: Any) -> dict[str, Any]:
    """A version-1 snapshot of the main tree running; `fields` replace or add top-level fields."""
    snap: dict[str, Any] = {"version": 1, "trial_id": "t-1", "tree": "cannulation", "tick": 720, "stamp_s": 12.0,
                            "changed": True, "phase": "main",
                            "nodes": [dict(n, status="RUNNING") for n in MAIN_HALTED[:1]] + MAIN_HALTED[1:3],
                            "entries": ENTRIES}
    snap.update(fields)
    return snap


def _old_snapshot() -> dict[str, Any]:
    """A snapshot as published before `after`/`ended` (and `phase`, `version`) existed."""
    snap = _snapshot()
    for key in ("version", "phase", "changed"):
        del snap[key]
    return snap


CASES: list[dict[str, Any]] = [
    {"name": "abort", "status": {"snapshot": _snapshot(phase="abort", nodes=ABORT_TREE, after=HALTED_AFTER)}},
    {"name": "ended-failure", "status": {"snapshot": _snapshot(
        phase="abort", nodes=ABORT_TREE, after=HALTED_AFTER,
        ended={"status": "failure", "reason": "insert failed; abort policy: completed"})}},
    {"name": "ended-success", "status": {"snapshot": _snapshot(
        ended={"status": "success", "reason": "tree succeeded"}, after=None)}},
    {"name": "old", "status": {"snapshot": _old_snapshot()}},
    {"name": "stalled", "status": {"snapshot": _old_snapshot(), "snapshot_age_s": 12.0}},
    {"name": "sent-goal-only", "status": {"snapshot": _snapshot(entries={"tip_px": [1, 2]}),
                                          "goal_sent": {"u_px": 100.5, "v_px": 200.25, "stamp_s": 1.0}}},
    {"name": "malformed", "status": {"snapshot": {
        "trial_id": 5, "tree": None, "tick": "x", "stamp_s": "t", "phase": 3, "nodes": "oops",
        "entries": [1, 2], "after": "x", "ended": 5}}},
    {"name": "malformed-fields", "status": {"snapshot": _snapshot(
        phase="abort",
        nodes=[{"id": "a", "name": "root", "status": "WEIRD", "parent": None, "children": ["b", "a", 7, None]},
               {"id": "b", "name": "kid", "parent": "a", "children": ["a"], "message": 42},
               None, "x", {"id": True, "name": "bool id"}],
        after={"status": 3, "reason": None, "nodes": "x"}, ended={"status": None, "reason": 4},
        entries={"goal_px": ["a", 1], "contact_tip_m": ["x", 0.001], "depth_m": {"x": 1}})}},
    {"name": "after-without-nodes", "status": {"snapshot": _snapshot(
        phase="abort", nodes=ABORT_TREE, after={"status": "timeout", "reason": 7, "nodes": [None, 3]})}},
]


@contextlib.contextmanager
def _served() -> Iterator[str]:
    """A console server (no bridge) holding one frame and one snapshot, and no frame coming after them."""
    state = ConsoleState()
    state.on_frame(_frame(1))
    state.on_snapshot(_snapshot())
    server = ConsoleServer(0, state, None)
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.port}/"
    finally:
        server.stop()
        thread.join(timeout=5.0)


@pytest.fixture(scope="module")
def shown(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """What the page showed for the live state and for each case (one browser run for the module)."""
    tmp = tmp_path_factory.mktemp("page")
    cases = tmp / "cases.json"
    cases.write_text(json.dumps(CASES))
    with _served() as url:
        proc = subprocess.run(["node", str(BROWSER_DIR / "console_check.mjs"), "--url", url, "--shots",
                               str(tmp / "shots"), "page", str(cases)], capture_output=True, text=True,
                              timeout=120, cwd=BROWSER_DIR)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    assert lines, f"playwright script printed no result (exit {proc.returncode}): {proc.stderr[-3000:]}"
    result: dict[str, Any] = json.loads(lines[-1])
    print(f"screenshots: {tmp / 'shots'}")
    yield result


def _ok(result: dict[str, Any]) -> None:
    assert result["ok"], result.get("error")


def _case(result: dict[str, Any], name: str) -> dict[str, Any]:
    """What the page showed for case `name`, which must have rendered without an error in the page."""
    _ok(result)
    page: dict[str, Any] = result["cases"][name]
    assert page["renderError"] is None, page["renderError"]
    return page


def test_the_page_loads_and_shows_the_newest_frame_when_no_further_frame_comes(shown) -> None:
    _ok(shown)
    assert shown["consoleErrors"] == []
    for when in ("loaded", "live"):  # after the first load, and after a reload
        page = shown[when]
        assert page["readyState"] == "complete", when
        assert page["naturalWidth"] == 640 and page["framesDrawn"] > 0, (when, page)


def test_the_goal_line_follows_the_trees_goal(shown) -> None:
    _ok(shown)
    assert shown["live"]["goalInfo"] == "goal: (396.00, 233.00) px"
    assert _case(shown, "sent-goal-only")["goalInfo"].startswith("goal sent: (100.50, 200.25) px")
    assert _case(shown, "malformed-fields")["goalInfo"] == "goal: none — click a vein on the image"


@pytest.mark.parametrize(("key", "text"), [
    ("contact_tip_m", "[1.235, -0.004, 0.300] mm"),
    ("insertion_depth_m", "42.5 µm"),
    ("navigated_stamp_s", "12.346 s"),
    ("ncc_drop", "0.01234"),
    ("p_puncture", "0.5"),
    ("tip_px", "[396.3, 233.9] px"),
    ("goal_px", "[396, 233] px"),
    ("rcm_error_um", "3.142 µm"),
    ("tiny", "1.500e-6"),
    ("mpc_status", "ok"),
    ("contact_detected", "true"),
    ("nav_rejected_frames", "3"),
    ("tip_confidence", "—"),
])
def test_entries_keep_their_precision_and_units(shown, key: str, text: str) -> None:
    _ok(shown)
    assert shown["live"]["entries"][key] == text


def test_an_abort_shows_why_and_the_main_tree_as_halted(shown) -> None:
    page = _case(shown, "abort")
    assert [b["text"] for b in page["banners"]] == [
        "Abort policy running — after failure: insert: RobotOK: robot e-stopped"]
    assert page["trialState"]["text"] == "ABORT POLICY"
    titles = [s["title"] for s in page["sections"]]
    assert titles == ["abort policy", "main tree when halted"]
    abort, halted = page["sections"]
    assert [r["status"] for r in abort["rows"]] == ["SUCCESS", "SUCCESS"]
    insert = next(r for r in halted["rows"] if "insert" in r["text"])
    assert insert["status"] == "FAILURE" and "RobotOK: robot e-stopped" in insert["text"]
    assert [r["status"] for r in halted["rows"]] == ["FAILURE", "SUCCESS", "FAILURE", "INVALID"]


@pytest.mark.parametrize(("case", "words", "colour"), [
    ("ended-failure", "Trial ended: failure — insert failed; abort policy: completed", "bad"),
    ("ended-success", "Trial ended: success — tree succeeded", "ok"),
])
def test_the_trials_end_is_a_banner_and_replaces_running(shown, case: str, words: str, colour: str) -> None:
    page = _case(shown, case)
    ended = [b for b in page["banners"] if b["text"].startswith("Trial ended")]
    assert [b["text"] for b in ended] == [words] and colour in ended[0]["cls"].split()
    assert page["trialState"]["text"].startswith("ENDED") and "RUNNING" not in page["trialState"]["text"]


def test_an_old_snapshot_renders_as_before(shown) -> None:
    page = _case(shown, "old")
    assert page["banners"] == [] and page["trialState"]["text"] == "RUNNING"
    assert [s["title"] for s in page["sections"]] == [None]
    assert [r["status"] for r in page["sections"][0]["rows"]] == ["RUNNING", "SUCCESS", "FAILURE"]
    assert page["trial"] == "cannulation  trial t-1  tick 720  t=12.00 s"


def test_snapshots_that_stop_coming_do_not_stay_running(shown) -> None:
    state = _case(shown, "stalled")["trialState"]
    assert state["text"] == "no snapshot for 12 s" and "warn" in state["cls"]


def test_malformed_snapshots_are_ignored_field_by_field(shown) -> None:
    for name in shown["cases"]:
        _case(shown, name)  # no exception in the page for any case
    assert shown["consoleErrors"] == []
    bad = shown["cases"]["malformed"]
    assert bad["banners"] == [] and bad["entries"] == {}
    assert "malformed" in (bad["sections"][0]["note"] or "")
    fields = shown["cases"]["malformed-fields"]
    assert [b["text"] for b in fields["banners"]] == ["Abort policy running"]  # `after` of wrong types: ignored
    assert [r["text"].split(" [")[0].strip(" ?") for r in fields["sections"][0]["rows"]] == ["root", "kid"]
    assert fields["entries"]["contact_tip_m"] == "[x, 0.001]" and fields["entries"]["depth_m"] == '{"x":1}'
    no_nodes = shown["cases"]["after-without-nodes"]
    assert [b["text"] for b in no_nodes["banners"]] == ["Abort policy running — after timeout"]
    assert [s["title"] for s in no_nodes["sections"]] == ["abort policy"]
