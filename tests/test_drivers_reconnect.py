"""The camera driver's reconnection is for devices and pipelines: a source that is not a file and stops
delivering is reopened with back-off (a fake `cv2.VideoCapture` plays the device)."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
import zenoh
from fake_capture import H, W, script_captures
from zenoh_util import loopback_endpoint

from drivers.camera_opencv import Backoff, CameraPublisher, OpenCVCamera, OpenCVCameraConfig
from rvc_bt.errors import DeviceError
from rvc_bt.recording.log_capture import LogCapture
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, open_session


def _frame() -> np.ndarray:
    return np.zeros((H, W, 3), np.uint8)


@pytest.fixture()
def device_opens(monkeypatch: pytest.MonkeyPatch) -> Iterator[list[list[Any]]]:
    """Each `cv2.VideoCapture(...)` opens a device giving the next scripted frames; none left: no device."""
    yield script_captures(monkeypatch)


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
        device_opens: list[list[Any]], session: zenoh.Session, source: int | str) -> None:
    device_opens.extend([[_frame()] * 3, [_frame()] * 2])  # 3 frames, a drop, reopened: 2, a drop, then no device
    lines: list[str] = []
    publisher = _run(session, source, attempts=2, lines=lines)
    assert publisher.published == 5 and publisher.reconnects == 1 and publisher.loops == 0
    assert sum(line.startswith("camera dropped") for line in lines) == 2
    assert sum(line.startswith("camera reconnecting") for line in lines) == 3  # 1 + the 2 that failed
    assert not any(line.startswith("camera end of file") for line in lines)
