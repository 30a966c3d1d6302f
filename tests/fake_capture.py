"""A fake `cv2.VideoCapture` for the camera driver's tests: each capture opened plays a scripted list of
frames, then a failed read (end of file, or a dropped device); with no script left, a source that does
not open."""

from __future__ import annotations

from typing import Any

import cv2
import pytest

from drivers import camera_opencv

H, W = 6, 8


class FakeCapture:
    """cv2.VideoCapture's surface the driver uses: the scripted frames once, then a failed read."""

    def __init__(self, frames: list[Any], *, opens: bool = True) -> None:
        self._frames = list(frames)
        self._open = opens

    def isOpened(self) -> bool:  # OpenCV's name
        return self._open

    def read(self) -> tuple[bool, Any]:
        if not self._frames:
            return False, None
        return True, self._frames.pop(0)

    def get(self, prop: int) -> float:
        return {cv2.CAP_PROP_FPS: 30.0, cv2.CAP_PROP_FRAME_WIDTH: float(W),
                cv2.CAP_PROP_FRAME_HEIGHT: float(H)}.get(prop, 0.0)

    def set(self, _prop: int, _value: float) -> bool:
        return True

    def release(self) -> None:
        self._open = False


def script_captures(monkeypatch: pytest.MonkeyPatch) -> list[list[Any]]:
    """Make each `cv2.VideoCapture(...)` of the driver open the next list appended to the returned one."""
    scripts: list[list[Any]] = []

    def open_capture(_source: Any, _backend: int = 0) -> FakeCapture:
        return FakeCapture(scripts.pop(0)) if scripts else FakeCapture([], opens=False)

    monkeypatch.setattr(camera_opencv.cv2, "VideoCapture", open_capture)
    return scripts
