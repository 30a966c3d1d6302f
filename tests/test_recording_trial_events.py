"""What a recording says about the trial beyond the robot's own data: e-stops (and the console's Abort) on
the e-stop key, each frame once, log lines on the trial clock, and the seed the simulator reports."""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from zenoh_util import loopback_endpoint, stop_process

from rvc_bt.devices.embedded_sim import start_simulator, stop_simulator
from rvc_bt.executive.device_link import DeviceLink
from rvc_bt.recording import TrialRecorder, read_recording
from rvc_bt.recording.attach import resolve_seed, simulator_seed
from rvc_bt.transport.bus import TypedPublisher
from rvc_bt.transport.codec import EStop, Frame, RobotState
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, open_session

ROOT = Path(__file__).resolve().parents[1]


def _state(seq: int, stamp_s: float) -> RobotState:
    return RobotState(seq=seq, stamp_s=stamp_s, q=(0.0,), dq=(0.0,), mode="ok")


def _frame(seq: int, stamp_s: float) -> Frame:
    image = np.full((48, 64, 3), 40, np.uint8)
    return Frame(seq=seq, stamp_s=stamp_s, width=64, height=48, encoding="bgr8", px_per_mm=136.33, image=image)


def test_estops_and_the_console_abort_on_the_wire_are_recorded_on_the_trial_clock(tmp_path: Path) -> None:
    ep = loopback_endpoint()
    keys = Keys()
    rec_session = open_session(TransportConfig(listen=(ep,)))
    sender = open_session(TransportConfig(connect=(ep,)))
    publisher = TypedPublisher(sender, keys.estop, express=True, reliable_delivery=True)
    path = tmp_path / "estop.mcap"
    rec = TrialRecorder(path, rec_session, keys, {"seed": 1}, capture_logs=False)
    try:
        assert publisher.wait_for_subscribers(5.0)
        rec.on_tick(1, _state(1, 1.5), None, {})
        for _ in range(3):  # `rvc-bt estop` resends until the robot confirms: one event, not three
            publisher.put(EStop(engaged=True, source="rvc-bt estop@test", stamp_s=time.time()))
        time.sleep(0.5)
        rec.on_tick(2, _state(2, 2.0), None, {})
        publisher.put(EStop(engaged=True, source="console:abort", stamp_s=time.time()))
        time.sleep(0.5)
        rec.on_tick(3, _state(3, 2.5), None, {})
        publisher.put(EStop(engaged=False, source="console", stamp_s=time.time()))
        time.sleep(0.5)
    finally:
        rec.close()
        publisher.close()
        sender.close()
        rec_session.close()
    back = read_recording(path)
    got = [(e["type"], e["source"], e["stamp_s"]) for e in back.series("/rvc/events")
           if e["type"].startswith("estop")]
    assert got == [("estop", "rvc-bt estop@test", 1.5), ("estop", "console:abort", 2.0),
                   ("estop_released", "console", 2.5)]
    assert back.events("estop")[0]["detail"]["engaged"] is True
    lines = [(t, m["message"]) for t, m in back.topics["/rvc/log"]]
    assert lines == [(1.5, "e-stop engaged source=rvc-bt estop@test"), (2.0, "e-stop engaged source=console:abort"),
                     (2.5, "e-stop released source=console")]


def test_each_frame_seq_is_written_once(tmp_path: Path) -> None:
    path = tmp_path / "frames.mcap"
    rec = TrialRecorder(path, None, Keys(), {"seed": 1}, capture_logs=False)
    for seq, stamp in ((0, 0.0), (0, 0.0), (1, 1 / 30), (0, 0.0), (1, 1 / 30), (2, 2 / 30)):  # an idle sim repeats
        rec.record_frame(_frame(seq, stamp))
    rec.close()
    back = read_recording(path)
    assert [f["seq"] for f in back.frames] == [0, 1, 2]
    assert back.count("/rvc/camera/frame") == 3
    assert rec.repeated_frames == 3


def test_log_lines_carry_the_trial_clock_in_their_timestamp_too(tmp_path: Path) -> None:
    path = tmp_path / "logs.mcap"
    rec = TrialRecorder(path, None, Keys(), {"seed": 1}, capture_logs=False)
    rec.log(2, "before the first state", "test")
    rec.on_tick(1, _state(1, 2.25), None, {})
    rec.log(2, "after it", "test")
    rec.close()
    logs = read_recording(path).topics["/rvc/log"]
    assert [(t, m["timestamp"]) for t, m in logs] == [(0.0, {"sec": 0, "nsec": 0}),
                                                      (2.25, {"sec": 2, "nsec": 250_000_000})]


@pytest.mark.parametrize(("given", "reported", "expected"), [
    (None, 3, (3, "simulator")), (5, 3, (3, "simulator")), (5, None, (5, "--seed")), (None, None, (None, "unknown")),
], ids=["simulator", "simulator-wins", "given", "unknown"])
def test_resolve_seed(given: int | None, reported: int | None, expected: tuple[int | None, str]) -> None:
    assert resolve_seed(given, reported) == expected


def test_simulator_seed_is_asked_of_the_simulator_and_none_without_one() -> None:
    ep = loopback_endpoint()
    sim = start_simulator(["--seed", "7", "--listen", ep])
    link = None
    try:
        link = DeviceLink(TransportConfig(connect=(ep,)))
        assert simulator_seed(link.session, link.keys, timeout_s=5.0) == 7
        started = time.monotonic()
        assert simulator_seed(link.session, Keys("nobody"), timeout_s=0.3) is None
        assert time.monotonic() - started < 2.0
    finally:
        if link is not None:
            with contextlib.suppress(Exception):
                link.close()
        stop_simulator(sim)


def test_a_networked_run_records_the_seed_the_simulator_reports(tmp_path: Path) -> None:
    ep = loopback_endpoint()
    sim = subprocess.Popen([sys.executable, "-m", "rvc_bt.cli", "sim", "--seed", "3", "--listen", ep], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)  # its log: not read
    try:
        assert sim.stdout is not None
        deadline = time.monotonic() + 60
        line = ""
        while "ready" not in line and time.monotonic() < deadline and sim.poll() is None:
            line = sim.stdout.readline()
        assert "ready" in line, "the simulator did not become ready"
        rec, summary = tmp_path / "net.mcap", tmp_path / "net.json"
        run = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "run", "trees/navigate_only.yaml", "--connect", ep,
                              "--goal", "330,250", "--allow-off-vein", "--max-duration", "3", "--record", str(rec),
                              "--json", str(summary)], cwd=ROOT, capture_output=True, text=True, timeout=180)
        assert run.returncode in (0, 1), run.stderr[-3000:]
    finally:
        stop_process(sim)
    back = read_recording(rec)
    assert back.meta["seed"] == 3 and back.meta["seed_source"] == "simulator"
    assert back.series("/rvc/meta")[0]["seed"] == 3
    assert back.events("trial_end")[0]["detail"]["seed"] == 3
    assert json.loads(summary.read_text())["seed"] == 3
