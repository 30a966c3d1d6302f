"""The web console: its state store (history per trial, JPEG once per frame), its HTTP API over a real Zenoh
session (frames in, goals and e-stops out, foreign requests refused), and the page itself in Debian's
headless Chromium driven by Playwright: frames show, a click on a vein sets the goal that a running tree
then navigates to (checked against the simulator's truth in the run's --json summary), e-stop and reset.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from browser_env import BROWSER_DIR, browser_missing
from zenoh_util import free_port, loopback_endpoint, stop_process, wait_for_line, wait_until

from rvc_bt.console.app import Console
from rvc_bt.console.state import ConsoleState
from rvc_bt.errors import UsageError
from rvc_bt.transport.bus import TypedPublisher, TypedSubscriber
from rvc_bt.transport.codec import EStop, Frame, Goal, JsonMessage, RobotState
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, open_session

ROOT = Path(__file__).resolve().parents[1]


def _frame(seq: int, width: int = 64, height: int = 48) -> Frame:
    rng = np.random.default_rng(seq)
    image = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
    return Frame(seq=seq, stamp_s=seq / 30, width=width, height=height, encoding="bgr8", px_per_mm=136.33,
                 image=image)


def _snapshot(trial: str, stamp_s: float, **entries: Any) -> dict[str, Any]:
    return {"trial_id": trial, "tree": "t", "tick": int(stamp_s * 60), "stamp_s": stamp_s, "nodes": [],
            "entries": entries}


# ---------------------------------------------------------------------------------------------- state


def test_history_collects_scores_and_tip_and_starts_over_for_a_new_trial() -> None:
    state = ConsoleState()
    state.on_snapshot(_snapshot("a", 1.0, tip_px=[10.0, 20.0], ncc_drop=0.1))
    state.on_snapshot(_snapshot("a", 1.0, ncc_drop=0.9))  # same stamp: not a new point
    state.on_snapshot(_snapshot("a", 2.0, tip_px=[11.0, 21.0], ncc_drop=0.2, p_puncture=0.5))
    cursor, points, reset = state.history_since(0)
    assert (cursor, reset) == (2, False)
    assert [p["t"] for p in points] == [1.0, 2.0]
    assert points[0]["tip"] == [10.0, 20.0] and points[0]["p_puncture"] is None
    assert points[1]["ncc_drop"] == 0.2 and points[1]["p_puncture"] == 0.5
    assert state.history_since(cursor)[1] == []
    state.on_snapshot(_snapshot("b", 0.5, ncc_drop=None))
    cursor_b, points_b, reset_b = state.history_since(cursor)
    assert [p["t"] for p in points_b] == [0.5] and cursor_b == 3 and reset_b is False
    _, again, reset_old = state.history_since(0)  # a reader from before trial b must start over
    assert reset_old is True and [p["t"] for p in again] == [0.5]


def test_history_drops_the_oldest_points_and_tells_slow_readers_to_start_over() -> None:
    state = ConsoleState(history_points=3)
    for i in range(5):
        state.on_snapshot(_snapshot("a", float(i), ncc_drop=i / 10))
    cursor, points, reset = state.history_since(1)
    assert reset is True and cursor == 5 and [p["t"] for p in points] == [2.0, 3.0, 4.0]
    assert state.history_since(4)[1][0]["t"] == 4.0


def test_jpeg_is_encoded_once_per_frame_and_decodes_to_the_frame() -> None:
    state = ConsoleState()
    assert state.jpeg() is None and state.wait_frame(-1, 0.01) is None
    state.on_frame(_frame(7))
    first = state.jpeg()
    assert first is not None and first[0] == 7 and first is state.jpeg()
    decoded = cv2.imdecode(np.frombuffer(first[1], np.uint8), cv2.IMREAD_COLOR)
    assert decoded.shape == (48, 64, 3)
    state.on_frame(_frame(8))
    second = state.jpeg()
    assert second is not None and second[0] == 8 and second[1] != first[1]
    assert state.wait_frame(7, 0.01) == 8 and state.wait_frame(8, 0.01) is None


def test_status_reports_robot_mode_estop_and_frame_header() -> None:
    state = ConsoleState()
    v0 = state.version
    state.on_robot_state(RobotState(seq=1, stamp_s=0.1, q=(0.0,), dq=(0.0,), mode="ok"))
    state.on_robot_state(RobotState(seq=2, stamp_s=0.2, q=(0.0,), dq=(0.0,), mode="ok"))  # same mode: quiet
    assert state.version == v0 + 1
    state.on_estop(EStop(engaged=True, source="pedal", stamp_s=3.0))
    state.on_frame(_frame(3))
    status = state.status()
    assert status["robot"]["mode"] == "ok" and status["robot"]["seq"] == 2
    assert status["estop"] == {"engaged": True, "source": "pedal", "stamp_s": 3.0}
    assert status["frame"]["width"] == 64 and status["frame"]["seq"] == 3 and status["frame"]["age_s"] >= 0
    json.dumps(status)  # JSON-ready


def test_status_reports_how_old_the_newest_snapshot_is() -> None:
    state = ConsoleState()
    assert state.status()["snapshot_age_s"] is None  # the page shows "no trial", not a stalled one
    state.on_snapshot(_snapshot("a", 1.0))
    first = state.status()["snapshot_age_s"]
    time.sleep(0.05)
    later = state.status()["snapshot_age_s"]
    assert 0.0 <= first < later  # grows while the executive publishes nothing (the page: "no snapshot for N s")


# ---------------------------------------------------------------------------------------------- HTTP + Zenoh


@pytest.fixture
def attached() -> Iterator[tuple[Console, Any, Keys]]:
    """A console listening on a free Zenoh endpoint and a peer session (the 'trial') connected to it."""
    endpoint = loopback_endpoint()
    console = Console(TransportConfig(listen=(endpoint,)), port=0).start()
    peer = open_session(TransportConfig(connect=(endpoint,)))
    try:
        yield console, peer, Keys()
    finally:
        peer.close()
        console.close()


def _post(url: str, body: object, headers: dict[str, str] | None = None) -> tuple[int, dict[str, Any]]:
    data = json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method="POST",
                                 headers={"Content-Type": "application/json", **(headers or {})})
    try:
        with urllib.request.urlopen(req, timeout=5) as res:
            return res.status, json.loads(res.read())
    except urllib.error.HTTPError as exc:
        return exc.code, json.loads(exc.read())


def _get(url: str) -> tuple[int, bytes, dict[str, str]]:
    try:
        with urllib.request.urlopen(url, timeout=5) as res:
            return res.status, res.read(), dict(res.headers)
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read(), dict(exc.headers)


def test_frames_on_the_bus_are_served_as_jpeg_and_the_page_is_served(attached) -> None:
    console, peer, keys = attached
    assert _get(console.url + "frame.jpg")[0] == 503
    with TypedPublisher(peer, keys.frame) as frames:
        assert wait_until(lambda: (frames.put(_frame(5, 640, 480)), console.state.frames_received > 0)[1], 10.0,
                          period_s=0.05)
    status, body, headers = _get(console.url + "frame.jpg")
    assert status == 200 and headers["Content-Type"] == "image/jpeg" and int(headers["X-Frame-Seq"]) == 5
    assert cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR).shape == (480, 640, 3)
    page = _get(console.url)[1].decode()
    assert '<canvas id="feed"' in page and "/static/console.js" in page
    assert b"toFramePixel" in _get(console.url + "static/console.js")[1]
    assert _get(console.url + "static/../app.py")[0] == 404
    assert json.loads(_get(console.url + "api/status")[1])["frame"]["width"] == 640


def test_goal_post_publishes_a_goal_and_bad_goals_are_refused(attached) -> None:
    console, peer, keys = attached
    got: list[Goal] = []
    with TypedSubscriber(peer, keys.ui_goal, Goal, got.append), TypedPublisher(peer, keys.frame) as frames:
        assert wait_until(lambda: (frames.put(_frame(1, 640, 480)), console.state.frames_received > 0)[1], 10.0,
                          period_s=0.05)
        assert wait_until(console.bridge.goal_listeners, 10.0)
        status, reply = _post(console.url + "api/goal", {"u_px": 401.25, "v_px": 233.5})
        assert status == 200 and reply["executive_listening"] is True
        assert wait_until(lambda: bool(got), 5.0)
        assert (got[0].u_px, got[0].v_px, got[0].source) == (401.25, 233.5, "console")
        for body, words in [({"u_px": 700, "v_px": 10}, "off the 640x480 image"),
                            ({"u_px": -50, "v_px": 3}, "off the 640x480 image"),
                            ({"u_px": 10**400, "v_px": 3}, "expected a finite number of pixels"),
                            ({"u_px": "1", "v_px": 2}, "'u_px'"), ({"v_px": 2}, "'u_px'"), ([1, 2], "JSON object")]:
            status, reply = _post(console.url + "api/goal", body)
            assert status == 400 and words in reply["error"], (body, reply)
        time.sleep(0.2)
        assert len(got) == 1  # nothing refused reached the bus


@pytest.mark.parametrize(("headers", "words"), [
    ({"Content-Type": "text/plain"}, "application/json"),
    ({"Origin": "http://evil.example"}, "Origin"),
    ({"Host": "evil.example:80"}, "Host"),
], ids=["form-like content type", "foreign origin", "foreign host"])
def test_foreign_requests_cannot_set_a_goal(attached, headers: dict[str, str], words: str) -> None:
    console, _peer, _keys = attached
    status, reply = _post(console.url + "api/goal", {"u_px": 100, "v_px": 100}, headers)
    assert status == 403 and words in reply["error"]
    assert console.state.status()["goal_sent"] is None


def test_the_consoles_estop_and_goal_puts_are_never_dropped(attached) -> None:
    console, _peer, _keys = attached
    assert console.bridge._estops.never_drops and console.bridge._goals.never_drops


def test_estop_abort_and_reset_reach_the_bus(attached) -> None:
    console, peer, keys = attached
    got: list[EStop] = []
    with TypedSubscriber(peer, keys.estop, EStop, got.append):
        # The console subscribes to the e-stop key itself, so `has_subscribers` is true before the peer's
        # subscriber has reached it: wait until a probe on the console's session arrives at the peer.
        with TypedPublisher(console.bridge.session, keys.estop) as probe:
            assert wait_until(lambda: (probe.put(EStop(engaged=False, source="probe", stamp_s=0.0)),
                                       any(e.source == "probe" for e in got))[1], 10.0, period_s=0.05)
        time.sleep(0.1)  # let any probe still in flight land before the sequence starts
        got.clear()
        assert _post(console.url + "api/estop", {"engaged": True})[0] == 200
        assert _post(console.url + "api/abort", {})[0] == 200
        assert _post(console.url + "api/estop", {"engaged": False})[0] == 200
        status, reply = _post(console.url + "api/estop", {"engaged": "yes"})
        assert status == 400 and "'engaged'" in reply["error"]
        assert wait_until(lambda: len(got) >= 3, 5.0)
    assert [(e.engaged, e.source) for e in got] == [(True, "console"), (True, "console:abort"),
                                                   (False, "console")]
    assert console.state.status()["estop"]["engaged"] is False


def test_snapshots_reach_the_event_stream(attached) -> None:
    console, peer, keys = attached
    with TypedPublisher(peer, keys.bt_snapshot) as snaps:
        assert wait_until(lambda: (snaps.put(JsonMessage("snapshot", _snapshot("z", 1.5, ncc_drop=0.3))),
                                   console.state.status()["snapshot"] is not None)[1], 10.0, period_s=0.05)
    with urllib.request.urlopen(console.url + "events", timeout=5) as res:
        assert res.headers["Content-Type"] == "text/event-stream"
        lines = [res.readline().decode().strip() for _ in range(5)]
    assert lines[0] == "event: status" and json.loads(lines[1][len("data: "):])["snapshot"]["trial_id"] == "z"
    assert lines[3] == "event: history"
    history = json.loads(lines[4][len("data: "):])
    assert history["reset"] is True and history["points"][0]["ncc_drop"] == 0.3


def test_a_taken_port_is_a_usage_error() -> None:
    with Console(TransportConfig(listen=(loopback_endpoint(),)), port=0) as first:
        with pytest.raises(UsageError) as err:
            Console(TransportConfig(listen=(loopback_endpoint(),)), port=first.server.port)
        assert f"--port {first.server.port}" in str(err.value)


# ---------------------------------------------------------------------------------------------- the browser


browser = pytest.mark.skipif(bool(browser_missing()), reason=browser_missing() or "browser present")


def _rvc(*args: str) -> list[str]:
    return [sys.executable, "-m", "rvc_bt.cli", "--log-format", "json", "--log-level", "warning", *args]


@contextlib.contextmanager
def _trial_with_console(tmp_path: Path, tree: str, seed: int) -> Iterator[tuple[subprocess.Popen[str], str]]:
    """`rvc-bt run TREE --goal console --listen EP` and `rvc-bt console --connect EP`; yields the URL.

    Lockstep, not --realtime: a loaded machine (and the browser beside it) cannot starve FrameFresh. The
    simulated clock runs on while nobody clicks, so the wait and the budget are long in simulated seconds.
    """
    endpoint = loopback_endpoint()
    run_log = (tmp_path / "run.log").open("w")
    run = subprocess.Popen(_rvc("run", tree, "--seed", str(seed), "--goal", "console", "--set", "goal.timeout_s=3000",
                                "--max-duration", "3000", "--listen", endpoint, "--json", str(tmp_path / "run.json")),
                           cwd=ROOT, stdout=run_log, stderr=subprocess.STDOUT, text=True)
    console = subprocess.Popen(_rvc("console", "--connect", endpoint, "--port", "0"), cwd=ROOT,
                               stdout=subprocess.PIPE, stderr=(tmp_path / "console.log").open("w"), text=True)
    try:
        url = wait_for_line(console, "console: http://", 30.0).split("console: ", 1)[1].strip()
        yield run, url
    finally:
        stop_process(console)
        stop_process(run, timeout_s=10.0)
        run_log.close()


def _playwright(url: str, shots: Path, *mode: str, timeout_s: float = 240.0) -> dict[str, Any]:
    proc = subprocess.run(["node", str(BROWSER_DIR / "console_check.mjs"), "--url", url, "--shots", str(shots),
                           *mode], capture_output=True, text=True, timeout=timeout_s, cwd=BROWSER_DIR)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    assert lines, f"playwright script printed no result (exit {proc.returncode}): {proc.stderr[-3000:]}"
    result: dict[str, Any] = json.loads(lines[-1])
    assert result["ok"], f"{result.get('error')} (screenshots in {shots}); stderr: {proc.stderr[-2000:]}"
    return result


def _vein_pixel(url: str) -> tuple[int, int]:
    """A vein pixel near the tip, from the console's own frame and the tree's tip entry (no sim truth)."""
    from rvc_bt.executive.goal_picker import pick_goal

    status: dict[str, Any] = {}

    def tip_known() -> bool:
        status.update(json.loads(_get(url + "api/status")[1]))
        snap = status.get("snapshot") or {}
        return bool((snap.get("entries") or {}).get("tip_px")) and status.get("frame") is not None

    assert wait_until(tip_known, 60.0, period_s=0.2), f"no tip in the snapshots: {status}"
    image = cv2.imdecode(np.frombuffer(_get(url + "frame.jpg")[1], np.uint8), cv2.IMREAD_COLOR)
    u, v = pick_goal(image, tuple(status["snapshot"]["entries"]["tip_px"]))
    return round(u), round(v)


@browser
@pytest.mark.slow
def test_a_click_in_the_browser_sets_the_goal_the_tree_navigates_to(tmp_path: Path) -> None:
    shots = tmp_path / "shots"
    with _trial_with_console(tmp_path, str(ROOT / "trees/navigate_only.yaml"), seed=31) as (run, url):
        u, v = _vein_pixel(url)
        result = _playwright(url, shots, "goal", f"{u},{v}")
        run.wait(timeout=60)
    print(f"screenshots: {shots}")
    assert result["consoleErrors"] == []
    canvas = result["canvas"]
    assert (canvas["width"], canvas["height"]) == (640, 480)
    assert canvas["std"] > 5.0 and canvas["levels"] > 30, canvas  # a fundus, not a blank canvas
    assert result["displayScale"] != 1.0  # the click went through a scaled display
    sent = result["goalSent"]
    one_css_px = 1.0 / result["displayScale"] + 0.01  # Chrome reports whole CSS pixels for a mouse event
    assert abs(sent["u_px"] - u) <= one_css_px and abs(sent["v_px"] - v) <= one_css_px, (sent, u, v)
    assert result["navigate"]["status"] == "SUCCESS", result["navigate"]
    assert result["trajectoryPoints"] >= 2
    summary = json.loads((tmp_path / "run.json").read_text())
    # the tree took the clicked pixel, moved onto its vein's centreline when the click was beside it
    assert (summary["goal_given_px"] or summary["goal_px"]) == [sent["u_px"], sent["v_px"]], summary
    assert np.hypot(summary["goal_px"][0] - sent["u_px"], summary["goal_px"][1] - sent["v_px"]) <= 12.0, summary
    assert summary["outcome"] == "success", summary
    assert summary["xy_error_um"] is not None and summary["xy_error_um"] <= 15.0, summary  # simulator's truth
    for name in ("1-waiting", "2-navigating", "3-arrived"):
        assert (shots / f"{name}.png").stat().st_size > 10_000


@browser
@pytest.mark.slow
def test_estop_and_abort_buttons_latch_the_robot_and_reset_releases_it(tmp_path: Path) -> None:
    shots = tmp_path / "shots"
    with _trial_with_console(tmp_path, str(ROOT / "tests/run_trees/navigate_then_hold.yaml"), seed=32) as (_run, url):
        result = _playwright(url, shots, "estop")
    assert result["consoleErrors"] == []
    assert result["canvas"]["std"] > 5.0
    assert "ENGAGED" in result["estopBadge"] and result["robotBadge"] == "robot: estopped"
    assert result["robotAfterReset"] != "estopped"
    assert "ENGAGED (console:abort)" in result["abortBadge"]


def test_an_explicit_port_is_the_one_served() -> None:
    port = free_port()
    with Console(TransportConfig(listen=(loopback_endpoint(),)), port=port) as console:
        assert console.url == f"http://127.0.0.1:{port}/"
