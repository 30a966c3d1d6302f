"""Bad camera frames: what the OpenCV driver converts, what it skips and counts, and that a bad frame never
ends a run. The device is a fake `cv2.VideoCapture` fed a scripted list of frames; what is published is
checked on a real Zenoh subscriber.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import zenoh
from fake_capture import H, W, script_captures
from zenoh_util import loopback_endpoint

from drivers.camera_opencv import (
    Backoff,
    BadFrameError,
    CameraPublisher,
    OpenCVCamera,
    OpenCVCameraConfig,
    PixelEncoding,
    to_encoding,
)
from rvc_bt.errors import DeviceError
from rvc_bt.recording.log_capture import LogCapture
from rvc_bt.transport.bus import TypedSubscriber
from rvc_bt.transport.codec import Frame
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, open_session


def bgr(value: int) -> np.ndarray:
    return np.full((H, W, 3), value, np.uint8)


@pytest.fixture()
def fake_device(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[list[Any]]]:
    """Each `cv2.VideoCapture(...)` opens the next scripted list; none left: a source that does not open."""
    yield script_captures(monkeypatch)


@pytest.fixture()
def session() -> Iterator[zenoh.Session]:
    s = open_session(TransportConfig(listen=(loopback_endpoint(),), ns="badfr"))
    try:
        yield s
    finally:
        s.close()


@pytest.fixture()
def camera_lines() -> Iterator[list[str]]:
    """The camera driver's log lines while the test runs."""
    lines: list[str] = []
    capture = LogCapture(lambda _level, message, name: lines.append(message) if name == "drivers.camera"
                         else None)
    try:
        yield lines
    finally:
        capture.detach()


def _publish(session: zenoh.Session, expected: int, *, encoding: PixelEncoding = "bgr8",
             jpeg_quality: int | None = None) -> tuple[CameraPublisher, list[Frame], int | Exception]:
    """Run a publisher on the fake device until `expected` are out (or the device ends); what arrived."""
    keys = Keys("badfr")
    camera = OpenCVCamera(OpenCVCameraConfig(source="fake", px_per_mm=100.0, encoding=encoding))
    publisher = CameraPublisher(session, keys, camera, jpeg_quality=jpeg_quality,
                                backoff=Backoff(initial_s=0.01, max_attempts=1))
    stop = threading.Event()
    safety = threading.Timer(20.0, stop.set)
    safety.start()
    received: list[Frame] = []
    with TypedSubscriber(session, keys.frame, Frame, on_message=received.append) as sub:
        try:
            result: int | Exception = publisher.run(stop, max_frames=expected)
        except DeviceError as exc:  # the fake device ran out before `expected` frames were published
            result = exc
        finally:
            safety.cancel()
        if publisher.published:
            sub.wait_for(lambda f: f.seq >= publisher.published - 1, timeout_s=5.0)
        assert sub.errors == 0
    return publisher, received, result


def test_bad_frames_are_skipped_and_counted_and_the_run_goes_on(
        fake_device: list[list[Any]], session: zenoh.Session, camera_lines: list[str]) -> None:
    bgra = np.zeros((H, W, 4), np.uint8)
    bgra[..., 0], bgra[..., 1], bgra[..., 2], bgra[..., 3] = 11, 12, 13, 255
    fake_device.append([
        bgr(10), bgr(20),
        np.full((H, W, 3), 30 * 257, np.uint16),   # converted: 16-bit full range -> 30
        bgra,                                       # converted: alpha dropped
        np.zeros((H, W, 2), np.uint8),              # bad: 2 channels (raw YUYV)
        np.zeros(H * W * 3, np.uint8),              # bad: 1-D
        np.zeros((H, W, 3), np.float32),            # bad: float, no known range
        np.zeros((1, H, W, 3), np.uint8),           # bad: 4-D
        bgr(40), bgr(50),
    ])
    publisher, received, result = _publish(session, 6)
    assert result == 6, f"run ended with {result!r}"
    assert publisher.published == 6 and publisher.bad_frames == 4 and publisher.reconnects == 0
    assert "(1, 6, 8, 3)" in publisher.last_bad_frame  # the latest bad frame, the 4-D one
    assert [f.seq for f in received] == list(range(6))  # seq counts published frames: no gaps
    assert all(f.image.shape == (H, W, 3) and f.image.dtype == np.uint8 and f.encoding == "bgr8"
               for f in received)
    assert [int(f.image[0, 0, 0]) for f in received] == [10, 20, 30, 11, 40, 50]
    assert received[3].image[0, 0].tolist() == [11, 12, 13]
    # four bad frames within a second: one warning line; one line per converted source format
    assert sum(line.startswith("camera frame skipped") for line in camera_lines) == 1
    converted = [line for line in camera_lines if line.startswith("camera frames converted")]
    assert len(converted) == 2 and "uint16 HxWx3" in converted[0] and "uint8 HxWx4" in converted[1]
    assert any(line.startswith("camera publisher stopped") and "bad_frames=4" in line for line in camera_lines)


def test_mono8_camera_converts_16_bit_and_bgra_frames(fake_device: list[list[Any]],
                                                      session: zenoh.Session) -> None:
    fake_device.append([np.full((H, W), 65535, np.uint16), np.full((H, W, 4), 200, np.uint8),
                        np.full((H, W, 1), 7, np.uint8), np.zeros((H, W, 2), np.uint8), bgr(90)])
    publisher, received, result = _publish(session, 4, encoding="mono8")
    assert result == 4 and publisher.bad_frames == 1
    assert all(f.image.shape == (H, W) and f.encoding == "mono8" for f in received)
    assert [int(f.image[0, 0]) for f in received] == [255, 200, 7, 90]


def test_a_frame_the_codec_refuses_is_counted_not_fatal(fake_device: list[list[Any]],
                                                        session: zenoh.Session) -> None:
    fake_device.append([bgr(10), bgr(20), bgr(30)])
    publisher, received, result = _publish(session, 3, jpeg_quality=101)  # out of 1..100: WireError
    # every frame refused; the run ended only when the fake device ran out and did not reopen
    assert isinstance(result, DeviceError) and "gave up reconnecting" in str(result)
    assert publisher.published == 0 and publisher.bad_frames == 3 and received == []
    assert "jpeg_quality" in publisher.last_bad_frame


def test_the_background_reader_skips_a_bad_frame(fake_device: list[list[Any]]) -> None:
    fake_device.append([np.zeros((H, W, 2), np.uint8), bgr(60)])
    with OpenCVCamera(OpenCVCameraConfig(source="fake", px_per_mm=1.0)) as camera:
        camera.start_reader()
        image = camera.async_read(timeout_s=5.0)
    assert int(image[0, 0, 0]) == 60 and camera.bad_frames == 1


@pytest.mark.parametrize(("image", "encoding", "expected"), [
    (np.full((2, 3, 3), 5, np.uint8), "bgr8", np.full((2, 3, 3), 5, np.uint8)),
    (np.array([[0, 257, 32896, 65535]], np.uint16), "mono8", np.array([[0, 1, 128, 255]], np.uint8)),
    (np.dstack([np.full((2, 2), c, np.uint8) for c in (1, 2, 3, 4)]), "bgr8",
     np.dstack([np.full((2, 2), c, np.uint8) for c in (1, 2, 3)])),
    (np.full((2, 2, 1), 9, np.uint8), "bgr8", np.full((2, 2, 3), 9, np.uint8)),
    (np.full((2, 2), 9, np.uint8), "mono8", np.full((2, 2), 9, np.uint8)),
    (np.full((2, 2, 4), 100, np.uint8), "mono8", np.full((2, 2), 100, np.uint8)),
], ids=["bgr8-as-is", "uint16-full-range", "bgra-drops-alpha", "grey-hxwx1-to-bgr", "grey-as-is",
        "bgra-to-mono"])
def test_to_encoding_converts(image: np.ndarray, encoding: PixelEncoding, expected: np.ndarray) -> None:
    out = to_encoding(image, encoding)
    assert out.dtype == np.uint8 and out.flags.c_contiguous
    np.testing.assert_array_equal(out, expected)


@pytest.mark.parametrize(("image", "words"), [
    (np.zeros((2, 2, 2), np.uint8), "HxWx4 BGRA"),
    (np.zeros(12, np.uint8), "HxW grey"),
    (np.zeros((1, 2, 2, 3), np.uint8), "HxWx3 BGR"),
    (np.zeros((0, 4, 3), np.uint8), "(0, 4, 3)"),
    (np.zeros((2, 2, 3), np.float32), "uint8 or uint16"),
    (np.zeros((2, 2, 3), np.int16), "int16"),
    ("not an image", "numpy array"),
], ids=["two-channels", "one-d", "four-d", "empty", "float32", "int16", "not-an-array"])
def test_to_encoding_refuses(image: Any, words: str) -> None:
    with pytest.raises(BadFrameError) as err:
        to_encoding(image, "bgr8")
    assert words in str(err.value)
