"""The camera driver's reconnection is for devices and pipelines: a source that is not a file and stops
delivering is reopened with back-off (a fake `cv2.VideoCapture` plays the device)."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

import cv2
import numpy as np
import pytest
import zenoh
from zenoh_util import loopback_endpoint

from drivers import camera_opencv
from drivers.camera_opencv import Backoff, CameraPublisher, OpenCVCamera, OpenCVCameraConfig
from rvc_bt.errors import DeviceError
from rvc_bt.recording.log_capture import LogCapture
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, open_session

H, W = 6, 8


class FakeCapture:
    """cv2.VideoCapture's surface the driver uses: `frames` reads, then a failed read (a drop)."""

    def __init__(self, frames: int, *, opens: bool = True) -> None:
        self._left = frames
        self._open = opens

    def isOpened(self) -> bool:  # OpenCV's name
        return self._open

    def read(self) -> tuple[bool, Any]:
        if self._left <= 0:
            return False, None
        self._left -= 1
        return True, np.zeros((H, W, 3), np.uint8)

    def get(self, prop: int) -> float:
        return {cv2.CAP_PROP_FPS: 30.0, cv2.CAP_PROP_FRAME_WIDTH: float(W),
                cv2.CAP_PROP_FRAME_HEIGHT: float(H)}.get(prop, 0.0)

    def set(self, _prop: int, _value: float) -> bool:
        return True

    def release(self) -> None:
        self._open = False


@pytest.fixture()
def device_opens(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[int]]:
    """Each `cv2.VideoCapture(...)` opens a device giving the next count of frames; none left: no device."""
    scripts: list[int] = []

    def open_capture(_source: Any, _backend: int = 0) -> FakeCapture:
        return FakeCapture(scripts.pop(0)) if scripts else FakeCapture(0, opens=False)

    monkeypatch.setattr(camera_opencv.cv2, "VideoCapture", open_capture)
    yield scripts


@pytest.fixture()
def session() -> Iterator[zenoh.Session]:
    s = open_session(TransportConfig(listen=(loopback_endpoint(),), ns="recon"))
    try:
        yield s
    finally:
        s.close()


def _run(session: zenoh.Session, source: int | str, attempts: int, lines: list[str]) -> CameraPublisher:
    camera = OpenCVCamera(OpenCVCameraConfig(source=source, px_per_mm=100.0))
    publisher = CameraPublisher(session, Keys("recon"), camera, loop=True,
                                backoff=Backoff(initial_s=0.01, max_s=0.02, max_attempts=attempts))
    stop = threading.Event()
    safety = threading.Timer(20.0, stop.set)
    capture = LogCapture(lambda _level, message, name: lines.append(message) if name == "drivers.camera"
                         else None)
    safety.start()
    try:
        with pytest.raises(DeviceError, match=f"gave up reconnecting after {attempts} attempts"):
            publisher.run(stop)
    finally:
        safety.cancel()
        capture.detach()
    return publisher


@pytest.mark.parametrize("source", [0, "v4l2src ! videoconvert ! appsink"], ids=["index", "gstreamer"])
def test_a_device_that_drops_is_reconnected_until_the_attempts_run_out(
        device_opens: list[int], session: zenoh.Session, source: int | str) -> None:
    device_opens.extend([3, 2])  # 3 frames, a drop, reopened: 2 frames, a drop, then it never opens again
    lines: list[str] = []
    publisher = _run(session, source, attempts=2, lines=lines)
    assert publisher.published == 5 and publisher.reconnects == 1 and publisher.loops == 0
    assert sum(line.startswith("camera dropped") for line in lines) == 2
    assert sum(line.startswith("camera reconnecting") for line in lines) == 3  # 1 + the 2 that failed
    assert not any(line.startswith("camera end of file") for line in lines)
