"""Camera and replay drivers: the OpenCV device lifecycle, and the drivers as real processes over Zenoh.

Each test writes a small MJPG/AVI with cv2.VideoWriter whose frame i is a flat grey of value 20*i, so a
received frame says which file frame it was.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest
import zenoh
from zenoh_util import child_python, loopback_endpoint, stop_process, wait_for_line

from drivers.camera_opencv import Backoff, OpenCVCamera, OpenCVCameraConfig, load_px_per_mm, parse_source
from drivers.replay_video import VideoReplayConfig
from rvc_bt.errors import DeviceError, UsageError
from rvc_bt.transport.bus import TypedSubscriber, query
from rvc_bt.transport.codec import CameraInfo, Frame
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, open_session

FPS = 20.0
FRAMES = 10
SIZE = (64, 48)


def _grey_of(frame_index: int) -> int:
    return (20 * frame_index) % 256


def write_video(path: Path, frames: int = FRAMES, fps: float = FPS) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), fps, SIZE)
    assert writer.isOpened(), "this OpenCV build cannot write MJPG/AVI"
    try:
        for i in range(frames):
            writer.write(np.full((SIZE[1], SIZE[0], 3), _grey_of(i), np.uint8))
    finally:
        writer.release()
    return path


def _file_index(image: np.ndarray) -> int:
    """Which file frame an image came from (MJPG is lossy: nearest multiple of 20)."""
    return round(float(image.mean()) / 20.0)


@pytest.fixture()
def video(tmp_path: Path) -> Path:
    return write_video(tmp_path / "clip.avi")


@pytest.fixture()
def listener() -> Iterator[tuple[zenoh.Session, str]]:
    """A session in this process listening on a free port; the driver under test connects to it."""
    ep = loopback_endpoint()
    session = open_session(TransportConfig(listen=(ep,), ns="drv"))
    try:
        yield session, ep
    finally:
        session.close()


# ------------------------------------------------------------------------------------------ the device


def test_camera_lifecycle_on_a_file(video: Path) -> None:
    camera = OpenCVCamera(OpenCVCameraConfig(source=str(video), px_per_mm=136.33))
    assert not camera.is_connected
    with camera:
        assert camera.is_connected
        assert camera.actual_size == SIZE and camera.actual_fps == pytest.approx(FPS)
        images = [camera.read() for _ in range(FRAMES)]
        with pytest.raises(DeviceError, match="end of file"):
            camera.read()
    assert not camera.is_connected
    assert [_file_index(im) for im in images] == list(range(FRAMES))
    assert all(im.shape == (48, 64, 3) and im.dtype == np.uint8 for im in images)


def test_mono8_camera_gives_grey_images(video: Path) -> None:
    with OpenCVCamera(OpenCVCameraConfig(source=str(video), px_per_mm=1.0, encoding="mono8")) as camera:
        image = camera.read()
    assert image.shape == (48, 64)


def test_background_reader_serves_latest_and_async_read(video: Path) -> None:
    with OpenCVCamera(OpenCVCameraConfig(source=str(video), px_per_mm=1.0)) as camera:
        with pytest.raises(DeviceError, match="no frame yet"):
            camera.read_latest()
        camera.start_reader()
        first = camera.async_read(timeout_s=2.0)
        assert first.shape == (48, 64, 3)
        time.sleep(0.2)  # the file reads far faster than that: the reader reaches the end
        image, stamp_s = camera.read_latest()
        assert _file_index(image) == FRAMES - 1
        assert abs(stamp_s - time.time()) < 5.0
    assert not camera.is_connected


def test_missing_source_is_a_device_error_naming_it(tmp_path: Path) -> None:
    missing = str(tmp_path / "none.avi")
    with pytest.raises(DeviceError) as err:
        OpenCVCamera(OpenCVCameraConfig(source=missing, px_per_mm=1.0)).connect()
    assert missing in str(err.value)


def test_a_setting_the_device_refuses_is_read_back_and_reported(video: Path) -> None:
    camera = OpenCVCamera(OpenCVCameraConfig(source=str(video), px_per_mm=1.0, width=100))
    with pytest.raises(DeviceError) as err:
        camera.connect()
    assert "failed to set width=100" in str(err.value) and "actual_width=64" in str(err.value)
    assert not camera.is_connected


@pytest.mark.parametrize(("kwargs", "word"), [
    ({"px_per_mm": 0.0}, "px_per_mm"), ({"px_per_mm": float("nan")}, "px_per_mm"),
    ({"px_per_mm": 1.0, "fps": -1.0}, "fps"), ({"px_per_mm": 1.0, "width": 0}, "width"),
    ({"px_per_mm": 1.0, "encoding": "rgb"}, "encoding"),
], ids=["zero-scale", "nan-scale", "negative-fps", "zero-width", "bad-encoding"])
def test_bad_camera_config_is_a_usage_error(kwargs: dict, word: str) -> None:
    with pytest.raises(UsageError, match=word):
        OpenCVCameraConfig(source=0, **kwargs)


def test_px_per_mm_from_flag_or_calibration_file(tmp_path: Path) -> None:
    assert load_px_per_mm(136.33, None) == 136.33
    calib = tmp_path / "calib.json"
    calib.write_text(json.dumps({"px_per_mm": 140.5}))
    assert load_px_per_mm(None, calib) == 140.5
    with pytest.raises(UsageError, match="exactly one"):
        load_px_per_mm(None, None)
    with pytest.raises(UsageError, match="exactly one"):
        load_px_per_mm(1.0, calib)
    with pytest.raises(UsageError, match="not found"):
        load_px_per_mm(None, tmp_path / "missing.json")
    calib.write_text(json.dumps({"px_per_mm": -3}))
    with pytest.raises(UsageError, match="positive"):
        load_px_per_mm(None, calib)


def test_source_parsing_and_backoff() -> None:
    assert parse_source("0") == 0 and parse_source("12") == 12
    assert parse_source("clip.avi") == "clip.avi"
    assert parse_source("v4l2src ! videoconvert ! appsink") == "v4l2src ! videoconvert ! appsink"
    backoff = Backoff(initial_s=0.1, max_s=1.0)
    assert [backoff.delay_s(n) for n in (1, 2, 3, 4, 5, 9)] == pytest.approx([0.1, 0.2, 0.4, 0.8, 1.0, 1.0])


def test_replay_config_rejects_a_missing_file(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="not found"):
        VideoReplayConfig(path=tmp_path / "nope.avi", px_per_mm=1.0)


# ------------------------------------------------------------------------------------------ as processes


def _events(stderr: str) -> list[str]:
    """The `event` of each JSON log line a driver wrote (--log-format json)."""
    return [json.loads(line)["event"] for line in stderr.splitlines() if line.startswith("{")]


def test_camera_driver_paces_a_file_at_its_rate_and_stops_at_its_end(
        video: Path, listener: tuple[zenoh.Session, str]) -> None:
    """A video file is not a device that drops: frames go out at the file's 20 fps (as CameraInfo says),
    and at the end the driver says so and exits 0, whatever --reconnect-attempts allows."""
    session, ep = listener
    keys = Keys("drv")
    arrivals: list[tuple[int, float, int]] = []

    def on_frame(f: Frame) -> None:
        arrivals.append((f.seq, time.monotonic(), _file_index(f.image)))

    args = ["drivers", "--log-format", "json", "camera", "--source", str(video), "--px-per-mm", "136.33",
            "--connect", ep, "--ns", "drv", "--reconnect-attempts", "2"]
    with TypedSubscriber(session, keys.frame, Frame, on_message=on_frame) as frames, \
            child_python(args, module=True) as proc:
        wait_for_line(proc, '"ready"', timeout_s=20.0)
        info = query(session, keys.camera_info, CameraInfo, timeout_s=5.0)
        proc.wait(timeout=20.0)
        time.sleep(0.1)
        _, stderr = stop_process(proc)
    assert proc.returncode == 0, stderr[-2000:]
    assert info == CameraInfo(width=64, height=48, px_per_mm=136.33, frame_rate_hz=FPS, name="microscope")
    seqs = [a[0] for a in arrivals]
    assert seqs == list(range(seqs[0], FRAMES)), seqs  # the first may go out before we subscribed
    assert [a[2] for a in arrivals] == seqs
    gaps = np.diff([a[1] for a in arrivals])
    assert float(np.median(gaps)) == pytest.approx(1 / FPS, abs=0.015), f"gaps {gaps}"
    events = _events(stderr)
    assert any(e.startswith("camera end of file") for e in events), events
    assert "camera reconnecting" not in events and "camera dropped" not in events
    assert frames.errors == 0


def test_camera_driver_loops_a_file_with_loop(video: Path, listener: tuple[zenoh.Session, str]) -> None:
    session, ep = listener
    keys = Keys("drv")
    args = ["drivers", "--log-format", "json", "camera", "--source", str(video), "--px-per-mm", "136.33",
            "--connect", ep, "--ns", "drv", "--max-rate-hz", "200", "--loop", "--reconnect-attempts", "0"]
    with TypedSubscriber(session, keys.frame, Frame) as frames, child_python(args, module=True) as proc:
        wait_for_line(proc, '"ready"', timeout_s=20.0)
        last = frames.wait_for(lambda f: f.seq >= 2 * FRAMES + 2, timeout_s=15.0)
        info = query(session, keys.camera_info, CameraInfo, timeout_s=5.0)
        _, stderr = stop_process(proc)
    assert last is not None, f"frames received: {frames.received}; driver stderr: {stderr[-2000:]}"
    assert last.width == 64 and last.height == 48 and last.px_per_mm == 136.33
    assert _file_index(last.image) == last.seq % FRAMES  # seq goes on counting over the passes
    assert info.frame_rate_hz == 200.0  # the rate its frames go out at
    events = _events(stderr)
    assert "camera looped" in events and "camera reconnecting" not in events
    assert frames.errors == 0


def test_replay_of_a_recording_points_to_rvc_bt_replay(tmp_path: Path) -> None:
    recording = tmp_path / "trial.mcap"
    recording.write_bytes(b"\x89MCAP0\r\n")
    with pytest.raises(UsageError, match="rvc-bt replay") as err:
        VideoReplayConfig(path=recording, px_per_mm=1.0)
    assert "trial.mcap" in str(err.value)
    proc = subprocess.run([*_python_m(), "replay", str(recording), "--px-per-mm", "1"], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2 and "rvc-bt replay" in proc.stderr, proc.stderr


def test_camera_driver_with_a_bad_source_exits_with_a_device_error(listener: tuple[zenoh.Session, str],
                                                                   tmp_path: Path) -> None:
    _, ep = listener
    missing = str(tmp_path / "none.avi")
    proc = subprocess.run([*_python_m(), "camera", "--source", missing, "--px-per-mm", "1", "--connect", ep],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1 and missing in proc.stderr
    assert '"ready"' not in proc.stdout  # a launcher waiting for it must not start against no camera


def test_replay_waiting_for_a_subscriber_stops_on_sigterm(video: Path, listener: tuple[zenoh.Session, str]) -> None:
    _, ep = listener
    args = ["drivers", "replay", str(video), "--px-per-mm", "100", "--wait-subscriber-s", "60", "--connect", ep,
            "--ns", "nobody"]
    with child_python(args, module=True) as proc:
        wait_for_line(proc, '"ready"', timeout_s=20.0)
        start = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10.0)  # it waited out the whole --wait-subscriber-s before
        waited_s = time.monotonic() - start
        _, stderr = stop_process(proc)
    assert proc.returncode == 0, stderr[-2000:]
    assert waited_s < 10.0 and "starting anyway" not in stderr


def test_driver_usage_errors_exit_2(tmp_path: Path) -> None:
    proc = subprocess.run([*_python_m(), "camera", "--source", "0"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2 and "--px-per-mm" in proc.stderr
    proc = subprocess.run([*_python_m(), "replay", str(tmp_path / "x.avi"), "--px-per-mm", "1"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "x.avi" in proc.stderr


@pytest.mark.parametrize(("argv", "words"), [
    (["replay", "{video}", "--px-per-mm", "100", "--jpeg-quality", "0"], "--jpeg-quality 0"),
    (["replay", "{video}", "--px-per-mm", "100", "--wait-subscriber-s", "nan"], "--wait-subscriber-s nan"),
    (["replay", "{video}", "--px-per-mm", "100", "--wait-subscriber-s", "-1"], "--wait-subscriber-s -1"),
    (["replay", "{video}"], "exactly one of --px-per-mm or --calibration"),
    (["camera", "--source", "{video}", "--px-per-mm", "100", "--max-rate-hz", "nan"], "--max-rate-hz nan"),
    (["camera", "--source", "{video}", "--px-per-mm", "100", "--reconnect-max-s", "0"], "--reconnect-max-s 0"),
    (["camera", "--source", "{video}", "--px-per-mm", "100", "--reconnect-attempts", "-2"],
     "--reconnect-attempts -2"),
    (["camera", "--source", "{video}", "--px-per-mm", "100", "--jpeg-quality", "101"], "--jpeg-quality 101"),
], ids=["replay-jpeg-0", "replay-wait-nan", "replay-wait-negative", "replay-no-scale", "camera-rate-nan",
        "camera-backoff-0", "camera-attempts-negative", "camera-jpeg-101"])
def test_driver_flags_are_refused_before_a_session_opens(argv: list[str], words: str, video: Path,
                                                        monkeypatch: pytest.MonkeyPatch,
                                                        capsys: pytest.CaptureFixture[str]) -> None:
    import drivers.__main__ as entry

    def no_session(*_args: object, **_kwargs: object) -> None:
        raise AssertionError("a session was opened although a flag was bad")

    monkeypatch.setattr(entry, "open_session", no_session)
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        code = entry.main([a.replace("{video}", str(video)) for a in argv])
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    err = capsys.readouterr().err
    assert code == 2, err
    assert words in err and "camera:" not in err.split("error:", 1)[1], err


def _python_m() -> list[str]:
    import sys

    return [sys.executable, "-m", "drivers"]


def test_replay_keeps_the_file_timing_and_ends(tmp_path: Path, listener: tuple[zenoh.Session, str]) -> None:
    session, ep = listener
    clip = write_video(tmp_path / "timed.avi", frames=12, fps=FPS)
    arrivals: list[tuple[int, float, int]] = []

    def on_frame(f: Frame) -> None:
        arrivals.append((f.seq, time.monotonic(), _file_index(f.image)))

    args = ["drivers", "replay", str(clip), "--px-per-mm", "136.33", "--connect", ep, "--ns", "drv",
            "--wait-subscriber-s", "10"]
    with TypedSubscriber(session, Keys("drv").frame, Frame, on_message=on_frame) as frames, \
            child_python(args, module=True) as proc:
        wait_for_line(proc, '"ready"', timeout_s=20.0)
        proc.wait(timeout=20.0)  # no --loop: the driver exits at the end of the file
        time.sleep(0.1)
    assert proc.returncode == 0
    assert [a[0] for a in arrivals] == list(range(12)), f"seqs {[a[0] for a in arrivals]}"
    assert [a[2] for a in arrivals] == list(range(12))
    gaps = np.diff([a[1] for a in arrivals])
    assert float(np.median(gaps)) == pytest.approx(1 / FPS, abs=0.015), f"gaps {gaps}"
    span = arrivals[-1][1] - arrivals[0][1]
    assert span == pytest.approx(11 / FPS, abs=0.15)
    assert frames.errors == 0


def test_replay_loops_and_serves_camera_info(tmp_path: Path, listener: tuple[zenoh.Session, str]) -> None:
    session, ep = listener
    keys = Keys("drv")
    clip = write_video(tmp_path / "loop.avi", frames=5, fps=FPS)
    args = ["drivers", "--log-format", "json", "replay", str(clip), "--px-per-mm", "100", "--connect", ep,
            "--ns", "drv", "--loop", "--speed", "4", "--encoding", "mono8", "--jpeg-quality", "90"]
    with TypedSubscriber(session, keys.frame, Frame) as frames, child_python(args, module=True) as proc:
        wait_for_line(proc, '"ready"', timeout_s=20.0)
        looped = frames.wait_for(lambda f: f.seq >= 12, timeout_s=15.0)
        info = query(session, keys.camera_info, CameraInfo, timeout_s=5.0)
        _, stderr = stop_process(proc)
    assert looped is not None and looped.encoding == "mono8" and looped.image.shape == (48, 64)
    assert _file_index(looped.image) == looped.seq % 5
    assert info == CameraInfo(width=64, height=48, px_per_mm=100.0, frame_rate_hz=4 * FPS, name="replay")
    assert '"replay looped"' in stderr
