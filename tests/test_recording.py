"""Trial recordings: what the recorder writes over a live simulator, that Foxglove's schemas are used, and
that a killed process still leaves a readable file."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from rvc_bt.errors import UsageError
from rvc_bt.recording import TrialRecorder, read_recording
from rvc_bt.transport.codec import Frame, RobotCommand, RobotState
from rvc_bt.transport.keys import Keys

ROOT = Path(__file__).resolve().parents[1]

# A child process: start the simulator, record a hand-driven lockstep loop (zero velocity, then a small
# joint motion), print "ticking" after a second of recording, and either finish or run until killed.
DRIVER = r"""
import sys, time
import numpy as np
from rvc_bt.devices.embedded_sim import free_loopback_endpoint, start_simulator, stop_simulator
from rvc_bt.executive.device_link import DeviceLink
from rvc_bt.executive.robot_link import RobotLink
from rvc_bt.recording import TrialRecorder
from rvc_bt.transport.session import TransportConfig
path, ticks = sys.argv[1], int(sys.argv[2])
ep = free_loopback_endpoint()
sim = start_simulator(["--seed", "3", "--listen", ep])
print(f"sim {sim.pid}", flush=True)
link = DeviceLink(TransportConfig(connect=(ep,)))
rec = None
try:
    info = link.fetch_info()
    rec = TrialRecorder(path, link.session, link.keys, {"seed": 3, "tree": "hand", "trial_id": "t3",
                        "px_per_mm": info.camera.px_per_mm}, flush_period_s=0.2)
    robot = RobotLink(link.commands, 5)
    last = -1
    started = time.monotonic()
    said = False
    tick = 0
    while ticks < 0 or tick < ticks:
        state = link.wait_state(last, 10.0)
        last = state.seq
        robot.begin_tick(state)
        robot.command(np.array([1e-4, 0, 0, 0, 0]) if tick > 10 else np.zeros(5))
        cmd = robot.flush()
        tick += 1
        link.publish_snapshot({"tick": tick, "stamp_s": state.stamp_s, "nodes": [], "changed": tick == 1})
        rec.on_tick(tick, state, cmd, {"ncc_score": 0.9, "tip_px": [300.0, 240.0],
                                      **({"contact_stamp_s": state.stamp_s} if tick == 20 else {})})
        if not said and time.monotonic() - started > 1.0 and tick > 30:
            print("ticking", flush=True)
            said = True
    print("done", flush=True)
finally:
    if rec is not None:
        rec.close({"status": "done"})
    link.close()
    stop_simulator(sim)
"""


def _drive(path: Path, ticks: int) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-c", DRIVER, str(path), str(ticks)], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})


def test_a_recorded_trial_holds_frames_state_commands_snapshots_truth_and_events(tmp_path: Path) -> None:
    path = tmp_path / "trial.mcap"
    proc = _drive(path, 60)
    try:
        _out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err[-3000:]
    rec = read_recording(path)
    assert rec.complete and rec.problem == ""
    assert rec.meta["seed"] == 3 and rec.meta["trial_id"] == "t3"
    assert rec.count("/rvc/robot/state") == 60
    assert rec.count("/rvc/robot/command") == 60
    # lockstep at 60 Hz with frames at 30 Hz: about one frame per two ticks (plus frame 0)
    assert 25 <= rec.count("/rvc/camera/frame") <= 35
    assert rec.count("/rvc/camera/frame_header") == rec.count("/rvc/camera/frame")
    seqs = [f["seq"] for f in rec.frames]
    assert seqs == sorted(set(seqs))  # each frame once (the idle simulator repeats frame 0 before the loop)
    assert rec.count("/rvc/sim/truth") >= 55
    assert rec.count("/rvc/bt/snapshot") >= 50
    image = rec.frame_image(0)
    assert image.shape == (480, 640, 3) and image.std() > 5  # a real rendered eye, not a blank
    states = rec.series("/rvc/robot/state")
    assert [s["tick"] for s in states] == list(range(1, 61))
    commands = rec.series("/rvc/robot/command")
    assert commands[0]["dq"] == [0.0] * 5 and commands[-1]["dq"][0] == pytest.approx(1e-4)
    assert states[-1]["q"][0] > states[0]["q"][0]  # the commanded joint moved, as recorded
    detected = rec.events("contact", source="executive")
    assert len(detected) == 1 and detected[0]["detail"]["tick"] == 20
    assert rec.events("trial_end")[0]["detail"] == {"status": "done"}
    scores = rec.series("/rvc/perception/scores")
    assert scores[0]["ncc_score"] == 0.9 and scores[0]["p_puncture"] is None


def test_recording_uses_foxglove_schemas_and_opens_with_the_mcap_reader(tmp_path: Path) -> None:
    path = tmp_path / "hand.mcap"
    rec = TrialRecorder(path, None, Keys(), {"seed": 1}, capture_logs=False)
    image = np.zeros((48, 64, 3), np.uint8)
    image[10:20, 10:30] = 200
    rec.record_frame(Frame(seq=0, stamp_s=0.5, width=64, height=48, encoding="bgr8", px_per_mm=136.33,
                           image=image))
    rec.record_truth({"stamp_s": 0.5, "tip_m": [0.001, 0.0, 0.002], "events": [{"type": "contact",
                                                                                "stamp_s": 0.5}]})
    rec.on_tick(1, RobotState(seq=1, stamp_s=0.5, q=(0.0,), dq=(0.0,), mode="ok"),
                RobotCommand(seq=1, stamp_s=0.5, deadline_s=0.55, dq=(0.0,)), {"ncc_score": float("nan")})
    rec.log(2, "hello", "test")
    rec.close()
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        by_topic = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        decoded = {ch.topic: json.loads(msg.data) for _s, ch, msg in reader.iter_messages()}
    assert by_topic["/rvc/camera/frame"] == "foxglove.CompressedImage"
    assert by_topic["/rvc/log"] == "foxglove.Log"
    assert by_topic["/rvc/sim/tip_pose"] == "foxglove.PoseInFrame"
    frame = decoded["/rvc/camera/frame"]
    assert frame["format"] == "jpeg" and frame["timestamp"] == {"sec": 0, "nsec": 500_000_000}
    assert decoded["/rvc/sim/tip_pose"]["pose"]["position"]["z"] == pytest.approx(0.002)
    assert decoded["/rvc/perception/scores"]["ncc_score"] is None  # NaN is not JSON: stored as null
    assert decoded["/rvc/log"]["message"] == "hello"
    assert decoded["/rvc/log"]["timestamp"] == {"sec": 0, "nsec": 500_000_000}  # the trial clock, not the wall
    back = read_recording(path)
    assert abs(float(back.frame_image(0)[15, 20].mean()) - 200) < 10


def test_a_killed_recording_process_leaves_a_readable_file_up_to_the_kill(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = _drive(path, -1)  # runs until killed
    sim_pid: int | None = None
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 90
        line = proc.stdout.readline()
        sim_pid = int(line.split()[1]) if line.startswith("sim ") else None
        while "ticking" not in line and time.monotonic() < deadline and proc.poll() is None:
            line = proc.stdout.readline()
        assert "ticking" in line, proc.stderr.read() if proc.stderr else ""
        time.sleep(0.6)  # past at least one flush period
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if sim_pid is not None:  # the simulator child was orphaned by the SIGKILL: stop it by its id
            with contextlib.suppress(ProcessLookupError):
                os.kill(sim_pid, signal.SIGTERM)
    rec = read_recording(path)
    assert not rec.complete  # no footer: the writer never got to finish
    assert rec.count("/rvc/robot/state") >= 30
    assert rec.count("/rvc/camera/frame") >= 10
    ticks = [s["tick"] for s in rec.series("/rvc/robot/state")]
    assert ticks == list(range(1, len(ticks) + 1))  # everything up to the cut, nothing missing in between


def test_reading_a_file_that_is_not_a_recording_names_it(tmp_path: Path) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"hello world")
    with pytest.raises(UsageError) as e:
        read_recording(bad)
    assert "not an MCAP file" in str(e.value) and "x.mcap" in str(e.value)
    with pytest.raises(UsageError, match="no such file"):
        read_recording(tmp_path / "missing.mcap")
