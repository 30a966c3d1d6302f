"""Republish a video file as the microscope camera, with the file's own timing (its FPS), optionally looping.

Frames go out on the frame key with the wire codec, on an absolute schedule (frame i at start + i/fps), so
a slow decode does not accumulate drift; CameraInfo is served on the info queryable as a live camera does.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import zenoh

from rvc_bt.errors import DeviceError, UsageError
from rvc_bt.log import get_logger
from rvc_bt.transport.bus import TypedPublisher, serve
from rvc_bt.transport.codec import CameraInfo, Frame
from rvc_bt.transport.keys import Keys

_log = get_logger("drivers.replay")


@dataclass(frozen=True, kw_only=True)
class VideoReplayConfig:
    """What to replay and how: `fps` overrides the file's rate, `speed` scales time (2.0 = twice as fast).

    `wait_for_subscriber_s` holds the first frame until someone subscribes (or that long), so a viewer
    started at the same moment sees the whole file.
    """

    path: Path
    px_per_mm: float
    loop: bool = False
    fps: float | None = None
    speed: float = 1.0
    encoding: str = "bgr8"
    jpeg_quality: int | None = None
    name: str = "replay"
    wait_for_subscriber_s: float = 0.0

    def __post_init__(self) -> None:
        if Path(self.path).suffix.lower() == ".mcap":
            raise UsageError(f"replay: {str(self.path)!r} is an rvc-bt recording (MCAP), not a video file: "
                             f"republish it with `rvc-bt replay {self.path}`")
        if Path(self.path).is_dir():
            raise UsageError(f"replay: {str(self.path)!r} is a folder, not a video file")
        if not Path(self.path).is_file():
            raise UsageError(f"replay: video file {str(self.path)!r} not found")
        if not (math.isfinite(self.px_per_mm) and self.px_per_mm > 0):
            raise UsageError(f"replay: px_per_mm must be finite and > 0, got {self.px_per_mm!r}")
        if self.fps is not None and not (math.isfinite(self.fps) and self.fps > 0):
            raise UsageError(f"replay: fps must be finite and > 0, got {self.fps!r}")
        if not (math.isfinite(self.speed) and self.speed > 0):
            raise UsageError(f"replay: speed must be finite and > 0, got {self.speed!r}")
        if self.encoding not in ("bgr8", "mono8"):
            raise UsageError(f"replay: encoding must be bgr8 or mono8, got {self.encoding!r}")


class VideoReplay:
    """Open a video file, learn its rate and size, and publish it frame by frame on its own clock."""

    def __init__(self, session: zenoh.Session, keys: Keys, config: VideoReplayConfig) -> None:
        self.session = session
        self.keys = keys
        self.config = config
        self.published = 0
        self.loops = 0
        try:
            cap = self._open()
        except DeviceError as exc:  # the file given is no video OpenCV can read: bad input, before anything runs
            raise UsageError(f"{exc} (not a video file, or a codec this OpenCV lacks)") from exc
        try:
            file_fps = float(cap.get(cv2.CAP_PROP_FPS))
            self.size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        finally:
            cap.release()
        if config.fps is None and not (math.isfinite(file_fps) and file_fps > 0):
            raise UsageError(f"replay {str(config.path)!r}: the file states no frame rate ({file_fps!r}); "
                             f"pass --fps")
        self.fps = config.fps or file_fps

    def _open(self) -> cv2.VideoCapture:
        cap = cv2.VideoCapture(str(self.config.path))
        if not cap.isOpened():
            cap.release()
            raise DeviceError(f"replay: OpenCV cannot open video {str(self.config.path)!r}")
        return cap

    def camera_info(self) -> CameraInfo:
        """The replayed stream as a camera: file size, px/mm, the rate frames go out at."""
        return CameraInfo(width=self.size[0], height=self.size[1], px_per_mm=self.config.px_per_mm,
                          frame_rate_hz=self.fps * self.config.speed, name=self.config.name)

    def run(self, stop: threading.Event) -> int:
        """Publish the file (again and again if looping) until it ends or `stop` is set; blocks.

        Returns the number of frames published.
        """
        period_s = 1.0 / (self.fps * self.config.speed)
        queryable = serve(self.session, self.keys.camera_info, self.camera_info)
        publisher = TypedPublisher(self.session, self.keys.frame)
        cap = self._open()
        if self.config.wait_for_subscriber_s > 0 and not publisher.wait_for_subscribers(
                self.config.wait_for_subscriber_s, stop) and not stop.is_set():
            _log.warning("replay: no subscriber yet, starting anyway", key=self.keys.frame,
                         waited_s=self.config.wait_for_subscriber_s)
        start_s = time.monotonic()
        _log.info("replay started", path=str(self.config.path), fps=self.fps, size=self.size,
                  loop=self.config.loop)
        try:
            while not stop.is_set():
                ok, image = cap.read()
                if not ok or image is None:
                    if not self.config.loop:
                        _log.info("replay finished", frames=self.published)
                        break
                    self.loops += 1
                    cap.release()
                    cap = self._open()
                    _log.info("replay looped", loops=self.loops, frames=self.published)
                    ok, image = cap.read()
                    if not ok:
                        raise DeviceError(f"replay {str(self.config.path)!r}: no frame after rewinding")
                due_s = start_s + self.published * period_s
                if stop.wait(max(0.0, due_s - time.monotonic())):
                    break
                publisher.put(self._frame(image), jpeg_quality=self.config.jpeg_quality)
                self.published += 1
        finally:
            cap.release()
            publisher.close()
            queryable.undeclare()
        return self.published

    def _frame(self, image: np.ndarray) -> Frame:
        if self.config.encoding == "mono8" and image.ndim == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        image = np.ascontiguousarray(image)
        height, width = image.shape[:2]
        return Frame(seq=self.published, stamp_s=time.time(), width=width, height=height,
                     encoding=self.config.encoding, px_per_mm=self.config.px_per_mm, image=image)
