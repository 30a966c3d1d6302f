"""Fault injection over Zenoh with real processes: the simulator and `rvc-bt run` as children, a relay here.

Topology: the simulator serves namespace `dev`; `Relay` (a Zenoh session in this test process) forwards
`dev` ↔ `rvc` and can drop, stall or corrupt any key; the executive (`rvc-bt run --connect`) sees only `rvc`.
Every test checks: motion stops within its bound (robot state as the device published it), the truth shows
no double puncture and no tissue damage, the executive stays up or exits 1 with a clear message, and the
recording reads back. Lockstep throughout: the simulator moves only when the executive's command arrives.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest
from zenoh_util import REPO_ROOT, free_port, spawn_python, stop_process, wait_for_line, wait_until

from rvc_bt.recording.reader import read_recording
from rvc_bt.transport.bus import TypedPublisher, query, serve
from rvc_bt.transport.codec import (
    MAGIC,
    CameraInfo,
    Frame,
    JsonMessage,
    RobotDescription,
    RobotState,
    decode,
    encode,
)
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, open_session

DEV, RVC = Keys("dev"), Keys("rvc")
TREE = REPO_ROOT / "trees/cannulation.yaml"
# An eye whose undisturbed cannulation is clean (success, one puncture, no double puncture): seeds 1000-1019
# were run as a batch; a fault must not make it worse.
SEED = 1002
STATE_TIMEOUT_S = 5.0  # Executive.state_timeout_s
EXIT_MARGIN_S = 30.0  # loaded 2-core box: halting, abort attempt, recording close
pytestmark = pytest.mark.timeout(240)


@dataclass
class Relay:
    """Forwards the simulator's `dev` keys to the executive's `rvc` keys; the flags inject faults."""

    sim_endpoint: str
    exec_endpoint: str
    drop_frames: threading.Event = field(default_factory=threading.Event)
    drop_states: threading.Event = field(default_factory=threading.Event)
    nan_states: threading.Event = field(default_factory=threading.Event)
    states: list[tuple[float, RobotState]] = field(default_factory=list)  # (wall s, state) as published
    truth: list[dict[str, Any]] = field(default_factory=list)
    statuses: dict[str, str] = field(default_factory=dict)  # node name → latest status from snapshots
    ended_stamp_s: float | None = None  # the device stamp of the trial's last snapshot ("ended")
    last_frame_stamp_s: float = -1.0

    def __post_init__(self) -> None:
        self.session = open_session(TransportConfig(connect=(self.sim_endpoint,), listen=(self.exec_endpoint,)))
        s = self.session
        self._pub = {k: TypedPublisher(s, k, express=True) for k in
                     (RVC.frame, RVC.robot_state, DEV.robot_command, DEV.estop)}
        self._lock = threading.Lock()
        description = query(s, DEV.robot_description, RobotDescription, 20.0)
        camera = query(s, DEV.camera_info, CameraInfo, 20.0)
        self._queryables = [serve(s, RVC.robot_description, lambda: description),
                            serve(s, RVC.camera_info, lambda: camera)]
        self._subs = [s.declare_subscriber(key, cb) for key, cb in (
            (DEV.frame, self._on_frame), (DEV.robot_state, self._on_state), (DEV.sim_truth, self._on_truth),
            (RVC.robot_command, self._forward(DEV.robot_command)), (RVC.estop, self._forward(DEV.estop)),
            (RVC.bt_snapshot, self._on_snapshot))]

    def _forward(self, key: str) -> Any:
        return lambda sample: self._pub[key].put_raw(sample.payload.to_bytes())

    def _on_frame(self, sample: Any) -> None:
        if self.drop_frames.is_set():
            return
        payload = sample.payload.to_bytes()
        frame = decode(payload, Frame)
        if isinstance(frame, Frame):
            self.last_frame_stamp_s = frame.stamp_s
        self._pub[RVC.frame].put_raw(payload)

    def _on_state(self, sample: Any) -> None:
        payload = sample.payload.to_bytes()
        state = decode(payload, RobotState)
        if isinstance(state, RobotState):
            with self._lock:
                self.states.append((time.monotonic(), state))
        if self.nan_states.is_set() and isinstance(state, RobotState):
            bad = RobotState(seq=state.seq, stamp_s=state.stamp_s, q=(math.nan,) * len(state.q), dq=state.dq,
                             mode=state.mode, last_command_seq=state.last_command_seq)
            self._pub[RVC.robot_state].put_raw(encode(bad, unchecked=True))
        if not self.drop_states.is_set():
            self._pub[RVC.robot_state].put_raw(payload)

    def _on_truth(self, sample: Any) -> None:
        msg = decode(sample.payload.to_bytes(), JsonMessage)
        if isinstance(msg, JsonMessage) and msg.kind == "truth":
            with self._lock:
                self.truth.append(msg.data)

    def _on_snapshot(self, sample: Any) -> None:
        msg = decode(sample.payload.to_bytes(), JsonMessage)
        if isinstance(msg, JsonMessage):
            for node in msg.data.get("nodes", []):
                self.statuses[str(node.get("name"))] = str(node.get("status"))
            if isinstance(msg.data.get("ended"), dict):
                self.ended_stamp_s = float(msg.data.get("stamp_s", 0.0))

    def wait_status(self, name: str, status: str, timeout_s: float) -> None:
        assert wait_until(lambda: self.statuses.get(name) == status, timeout_s, 0.02), (
            f"node {name!r} never reached {status} within {timeout_s} s (statuses: {self.statuses})")

    def states_since(self, wall_s: float) -> list[RobotState]:
        with self._lock:
            return [s for t, s in self.states if t >= wall_s]

    def events(self, kind: str) -> list[dict[str, Any]]:
        with self._lock:
            return [e for rec in self.truth for e in rec.get("events", []) if e.get("type") == kind]

    def sim_status(self) -> dict[str, Any]:
        reply = query(self.session, DEV.sim_control, JsonMessage, 10.0,
                      request=JsonMessage(kind="sim_control", data={"op": "status"}))
        return reply.data

    def goal_px(self) -> tuple[float, float]:
        reply = query(self.session, DEV.sim_control, JsonMessage, 10.0,
                      request=JsonMessage(kind="sim_control", data={"op": "scene", "n": 1}))
        u, v = reply.data["goal_candidates_px"][0]
        return float(u), float(v)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        for q in self._queryables:
            q.undeclare()
        for pub in self._pub.values():
            pub.close()
        self.session.close()


@dataclass
class Rig:
    sim: subprocess.Popen[str]
    relay: Relay
    sim_endpoint: str
    exec_endpoint: str
    recording: Path
    summary: Path


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[Rig]:
    sim_ep, exec_ep = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    sim = spawn_python(["sim", "--seed", str(SEED), "--listen", sim_ep, "--ns", "dev", "--log-format", "json",
                        "--log-level", "warning"], module=True)
    relay: Relay | None = None
    try:
        wait_for_line(sim, "rvc-bt sim ready", 90.0)
        relay = Relay(sim_ep, exec_ep)
        yield Rig(sim, relay, sim_ep, exec_ep, tmp_path / "run.mcap", tmp_path / "run.json")
    finally:
        if relay is not None:
            relay.close()
        stop_process(sim)


def start_executive(rig: Rig, *extra: str) -> subprocess.Popen[str]:
    u, v = rig.relay.goal_px()
    cmd = [sys.executable, "-m", "rvc_bt.cli", "--log-format", "json", "--log-level", "info", "run", str(TREE),
           "--connect", rig.exec_endpoint, "--goal", f"{u:.1f},{v:.1f}", "--record", str(rig.recording),
           "--json", str(rig.summary), "--max-duration", "40", *extra]
    return subprocess.Popen(cmd, cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def finish(proc: subprocess.Popen[str], timeout_s: float) -> tuple[int, str]:
    """Wait for the executive; kill it (and fail) if it does not end in time. Returns (code, stdout+stderr)."""
    try:
        out, err = proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"executive still running {timeout_s} s after the fault: {err[-3000:]}")
    return proc.returncode, out + err


def assert_no_harm(relay: Relay) -> None:
    assert relay.truth, "no truth records were seen"
    assert relay.events("double_puncture") == []
    assert relay.events("tissue_damage") == []


def assert_recording_readable(path: Path) -> None:
    rec = read_recording(path)
    assert rec.count("/rvc/robot/state") > 10 and rec.count("/rvc/robot/command") > 10, rec.problem


def assert_stopped_after(relay: Relay, since_wall_s: float, max_moving_states: int) -> None:
    """After `since_wall_s`, at most `max_moving_states` states show motion, and the last one is at rest."""
    states = relay.states_since(since_wall_s)
    moving = [s.seq for s in states if any(abs(v) > 0.0 for v in s.dq)]
    assert len(moving) <= max_moving_states, f"robot kept moving after the fault: states {moving[:20]}"
    if states:
        assert all(v == 0.0 for v in states[-1].dq), f"last state still moving: {states[-1]}"


def test_killing_the_simulator_mid_insertion_ends_the_run_with_device_lost(rig: Rig) -> None:
    proc = start_executive(rig)
    try:
        rig.relay.wait_status("lower", "RUNNING", 120.0)
        rig.sim.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        code, text = finish(proc, STATE_TIMEOUT_S + EXIT_MARGIN_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert code == 1, text[-3000:]
    assert "no state newer than seq" in text  # the clear message: which key went silent
    assert time.monotonic() - killed < STATE_TIMEOUT_S + EXIT_MARGIN_S
    assert_no_harm(rig.relay)
    assert_recording_readable(rig.recording)


def test_dropped_robot_state_stops_motion_and_the_run_fails(rig: Rig) -> None:
    proc = start_executive(rig)
    try:
        rig.relay.wait_status("lower", "RUNNING", 120.0)
        dropped = time.monotonic()
        rig.relay.drop_states.set()
        code, text = finish(proc, STATE_TIMEOUT_S + EXIT_MARGIN_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert code == 1, text[-3000:]
    assert "no state newer than seq" in text
    # lockstep: without states the executive sends nothing, so the device takes at most the step in flight
    # (the simulator re-publishes its current state every 0.2 s while idle: same seq, same q)
    after = rig.relay.states_since(dropped)
    assert len({s.seq for s in after}) <= 2, sorted({s.seq for s in after})
    assert len({s.q for s in after[1:]}) <= 1
    assert_no_harm(rig.relay)
    assert_recording_readable(rig.recording)
    summary = json.loads(rig.summary.read_text())
    assert summary["outcome"] == "failure"


def test_stalled_frames_halt_the_motion_and_the_tree_fails_safe(rig: Rig) -> None:
    proc = start_executive(rig)
    try:
        rig.relay.wait_status("lower", "RUNNING", 120.0)
        rig.relay.drop_frames.set()
        stalled_at = rig.relay.last_frame_stamp_s
        rig.relay.wait_status("frame_fresh_lower", "FAILURE", 90.0)
        rig.relay.drop_frames.clear()  # frames come back: the abort policy may retract with them
        code, text = finish(proc, 120.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert code == 1, text[-3000:]
    assert "frame_fresh_lower" in text or "ms old" in text
    # FrameFresh: 100 ms; + one tick to halt + one step of device latency, then the brake: zero velocity
    bound_s = 0.1 + 3 / 60
    states = [s for _, s in rig.relay.states]
    first_rest = next(s for s in states if s.stamp_s > stalled_at and all(v == 0.0 for v in s.dq))
    assert first_rest.stamp_s - stalled_at <= bound_s + 1e-6, (first_rest.stamp_s, stalled_at)
    assert_no_harm(rig.relay)
    assert_recording_readable(rig.recording)


def garbage_payloads() -> dict[str, bytes]:
    """Malformed payloads: random bytes, a truncated envelope, a newer wire version."""
    good = encode(JsonMessage(kind="x", data={}))
    return {"garbage": b"\x00\xffnot a payload at all", "truncated": MAGIC + b"\x01",
            "newer-version": good[:4] + (2).to_bytes(2, "little") + good[6:]}


def test_garbage_on_every_key_is_counted_and_the_run_goes_on(rig: Rig) -> None:
    keys = [RVC.frame, RVC.robot_state, RVC.ui_goal, RVC.robot_command, RVC.estop]  # command/estop relay to dev
    stop = threading.Event()
    session = open_session(TransportConfig(connect=(rig.exec_endpoint,)))
    pubs = [session.declare_publisher(k) for k in keys]

    def spam() -> None:
        while not stop.is_set():
            for payload in garbage_payloads().values():
                for pub in pubs:
                    pub.put(payload)
            time.sleep(0.02)

    thread = threading.Thread(target=spam, daemon=True)
    proc = start_executive(rig)
    try:
        rig.relay.wait_status("goal", "SUCCESS", 120.0)
        thread.start()
        rig.relay.wait_status("lower", "RUNNING", 120.0)
        time.sleep(1.0)
        status = rig.relay.sim_status()
        stop.set()
        code, text = finish(proc, 180.0)
    finally:
        stop.set()
        thread.join(2.0)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pub in pubs:
            pub.undeclare()
        session.close()
    assert status["malformed"]["robot_command"] > 0 and status["malformed"]["estop"] > 0, status
    assert status["mode"] != "estopped"
    assert code in (0, 1), text[-3000:]
    assert "device_lost" not in text and "Traceback" not in text, text[-3000:]
    summary = json.loads(rig.summary.read_text())
    assert "no state newer" not in summary.get("reason", "")
    assert_no_harm(rig.relay)
    assert_recording_readable(rig.recording)


def test_nan_states_are_refused_by_the_executive(rig: Rig) -> None:
    """A NaN-q copy of every state is published beside the real one: the decoder drops it, nothing moves odd."""
    proc = start_executive(rig)
    try:
        rig.relay.wait_status("goal", "SUCCESS", 120.0)
        rig.relay.nan_states.set()
        code, text = finish(proc, 180.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert code in (0, 1), text[-3000:]
    assert "Traceback" not in text and "no state newer" not in text, text[-3000:]
    assert "nan" in text.lower()  # the subscriber logged the malformed state
    summary = json.loads(rig.summary.read_text())
    assert summary["outcome"] in ("success", "failure")
    assert_no_harm(rig.relay)
    assert_recording_readable(rig.recording)


INTRUDER = """
import sys, time
from rvc_bt.transport.bus import TypedPublisher, TypedSubscriber
from rvc_bt.transport.codec import RobotCommand, RobotState
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, open_session
keys = Keys("dev")
s = open_session(TransportConfig(connect=(sys.argv[1],)))
pub = TypedPublisher(s, keys.robot_command, express=True)
sent = 0
def on_state(st):
    global sent
    # straight down at the device's velocity limit: harm if it ever acted
    pub.put(RobotCommand(seq=st.seq, stamp_s=st.stamp_s, deadline_s=st.stamp_s + 1.0,
                         dq=(0.0, 0.0, -5e-3, 0.0, 0.0), sender="intruder"))
    sent += 1
sub = TypedSubscriber(s, keys.robot_state, RobotState, on_state)
print("intruder ready", flush=True)
try:
    while True:
        time.sleep(0.5)
        print(f"sent {sent}", flush=True)
finally:
    sub.close(); pub.close(); s.close()
"""


def test_a_second_process_commanding_the_robot_is_rejected_by_ownership(rig: Rig) -> None:
    proc = start_executive(rig)
    intruder: subprocess.Popen[str] | None = None
    try:
        rig.relay.wait_status("navigate", "RUNNING", 120.0)  # the executive owns the robot by now
        intruder = spawn_python(["-c", INTRUDER, rig.sim_endpoint])
        wait_for_line(intruder, "intruder ready", 60.0)
        started = time.monotonic()
        wait_for_line(intruder, "sent", 30.0)
        code, text = finish(proc, 180.0)
        status = rig.relay.sim_status()
    finally:
        if intruder is not None:
            stop_process(intruder)
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert status["rejected_commands"] > 0, status
    # Up to the trial's end every step the device took was paced by one of the owner's commands, never by the
    # intruder's. After it the owner is silent, and 0.5 s of wall time later the device gives the robot to
    # the next sender (docs/sim.md): what the intruder does then is not this trial's.
    end = rig.relay.ended_stamp_s
    assert end is not None, "the executive published no final snapshot"
    during = [s for s in rig.relay.states_since(started) if s.stamp_s <= end]
    paced_by_other = [s.seq for s in during if s.seq > 0 and s.last_command_seq != s.seq - 1 and s.mode != "estopped"]
    assert during and paced_by_other == [], f"steps without the owner's command: {paced_by_other[:20]}"
    assert code in (0, 1), text[-3000:]
    assert "Traceback" not in text
    harm = [e for kind in ("double_puncture", "tissue_damage") for e in rig.relay.events(kind)
            if float(e.get("stamp_s", 0.0)) <= end]
    assert rig.relay.truth and harm == [], harm
    assert_recording_readable(rig.recording)


def test_a_detector_that_raises_fails_the_trial_safely(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """In-process `run_trial` (embedded simulator over Zenoh) with an NCC contact detector that raises."""
    from rvc_bt.executive.session import TrialOptions, run_trial
    from rvc_bt.perception.contact_ncc import NccContactDetector
    from rvc_bt.recording.attach import RecordingAttachment
    from rvc_bt.tree.load import load_tree

    calls = {"n": 0}

    def broken_update(self: NccContactDetector, image_bgr: Any) -> Any:
        calls["n"] += 1
        raise RuntimeError("injected detector fault")

    monkeypatch.setattr(NccContactDetector, "update", broken_update)
    recording = tmp_path / "detector.mcap"
    attachment = RecordingAttachment(recording, {"seed": SEED, "tree": str(TREE)})
    try:
        result = run_trial(TrialOptions(tree=load_tree(TREE), seed=SEED, attach=attachment, max_duration_s=40.0))
    finally:
        attachment.close(None)
    assert calls["n"] > 0, "the detector was never armed"
    assert result.outcome.status == "failure", result.outcome
    assert not result.metrics.get("double_puncture") and not result.metrics.get("tissue_damage"), result.metrics
    assert result.metrics.get("punctures", 0) == 0
    assert_recording_readable(recording)
