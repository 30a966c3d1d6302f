"""An OpenCV camera as an rvc-bt device: frames on the frame key, CameraInfo on its queryable.

`OpenCVCamera` is the device (cv2.VideoCapture: a device index, a video file or a GStreamer pipeline) with
the lerobot-style lifecycle; `CameraPublisher` puts its frames on Zenoh and reconnects, with a bounded
back-off, when a device or pipeline drops. A video file is not a device that drops: its frames go out at
the file's frame rate (or `max_rate_hz`), and at its end the publisher stops (or, with `loop`, starts the
file again); `drivers replay` is the file player with the more exact schedule.

What a device delivers is made into the configured encoding (bgr8 HxWx3 or mono8 HxW, uint8) by
`to_encoding`, frame by frame:

- uint16 (V4L2 Y16, GStreamer GRAY16/BGR16): scaled over the full range, round(v / 257), so 65535 is 255.
  A sensor that puts 10 or 12 bits in a 16-bit word comes out dark: have the pipeline deliver 8 bits.
  Frame-by-frame min/max stretching was not chosen: it would change brightness between frames under the
  NCC contact detector. Any other dtype (float, signed) has no range we could assume and is refused.
- HxWx4 (BGRA/BGRx, OpenCV's channel order): the fourth channel is dropped.
- HxW or HxWx1 grey, and HxWx3 BGR: converted to the encoding with cv2.cvtColor where they differ.
- Anything else (2 channels, e.g. raw YUYV; 1-D, 4-D or empty arrays) is refused.

A refused frame, or one the wire codec still rejects, is a bad frame: it is skipped, counted
(`CameraPublisher.bad_frames`, `last_bad_frame`; `OpenCVCamera.bad_frames` for the background reader),
logged at most once a second with the number suppressed, and the next frame is read. It is not a device
drop: no reconnection, and `seq` counts published frames only. The first frame of each kind that needed
converting is logged once ("camera frames converted").
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Literal

import cv2
import numpy as np
import zenoh

from rvc_bt.errors import DeviceError, RvcError, UsageError, WireError
from rvc_bt.log import RateLimitedLog, get_logger
from rvc_bt.transport.bus import TypedPublisher, serve
from rvc_bt.transport.codec import CameraInfo, Frame
from rvc_bt.transport.keys import Keys

_log = get_logger("drivers.camera")

PixelEncoding = Literal["bgr8", "mono8"]


class BadFrameError(RvcError, ValueError):
    """One frame from the device that cannot be made into the configured encoding; the next may be fine."""


class EndOfFileError(DeviceError):
    """A video-file source has no more frames (not a drop: reopening it would only start it again)."""


def to_encoding(image: np.ndarray, encoding: PixelEncoding,
                on_converted: Callable[[str], None] | None = None) -> np.ndarray:
    """Make a captured image into `encoding`: bgr8 HxWx3 or mono8 HxW, uint8, C-contiguous (see the module).

    `on_converted(kind)` is told, e.g. "uint16 HxWx3", when the source format needed more than a colour
    conversion. Does not block.

    Raises:
        BadFrameError: the dtype or shape has no sensible conversion (names both, and what is accepted).
    """
    if not isinstance(image, np.ndarray):
        raise BadFrameError(f"frame is a {type(image).__name__}, expected a numpy array")
    if image.ndim not in (2, 3) or image.size == 0 or (image.ndim == 3 and image.shape[2] not in (1, 3, 4)):
        raise BadFrameError(f"frame {image.dtype} {image.shape}: expected HxW grey, HxWx3 BGR or HxWx4 BGRA")
    kind = f"{image.dtype} HxW" if image.ndim == 2 else f"{image.dtype} HxWx{image.shape[2]}"
    if image.dtype == np.uint16:
        image = ((image.astype(np.uint32) * 255 + 32767) // 65535).astype(np.uint8)
    elif image.dtype != np.uint8:
        raise BadFrameError(f"frame {image.dtype} {image.shape}: expected dtype uint8 or uint16")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    elif image.ndim == 3 and image.shape[2] == 4:
        image = image[:, :, :3]  # BGRA/BGRx: drop the fourth channel
    image = np.ascontiguousarray(image)
    try:
        if encoding == "mono8" and image.ndim == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        elif encoding == "bgr8" and image.ndim == 2:
            image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    except cv2.error as exc:
        raise BadFrameError(f"frame {kind}: OpenCV could not convert it to {encoding}: {exc}") from None
    if on_converted is not None and kind not in ("uint8 HxW", "uint8 HxWx3"):
        on_converted(kind)
    return np.ascontiguousarray(image)


@dataclass(frozen=True, kw_only=True)
class OpenCVCameraConfig:
    """Settings of one OpenCV camera; fps/width/height are requested from the device only when given."""

    source: int | str
    px_per_mm: float
    fps: float | None = None
    width: int | None = None
    height: int | None = None
    encoding: PixelEncoding = "bgr8"
    name: str = "microscope"
    backend: int = cv2.CAP_ANY

    def __post_init__(self) -> None:
        if not (math.isfinite(self.px_per_mm) and self.px_per_mm > 0):
            raise UsageError(
                f"camera {self.source!r}: px_per_mm must be finite and > 0, got {self.px_per_mm!r}")
        if self.fps is not None and not (math.isfinite(self.fps) and self.fps > 0):
            raise UsageError(f"camera {self.source!r}: fps must be finite and > 0, got {self.fps!r}")
        for label, value in (("width", self.width), ("height", self.height)):
            if value is not None and value < 1:
                raise UsageError(f"camera {self.source!r}: {label} must be >= 1, got {value!r}")
        if self.encoding not in ("bgr8", "mono8"):
            raise UsageError(f"camera {self.source!r}: encoding must be bgr8 or mono8, got {self.encoding!r}")


def parse_source(text: str) -> int | str:
    """A `--source` flag: digits are a device index, anything else a file path or GStreamer pipeline."""
    return int(text) if text.strip().isdigit() else text


def load_px_per_mm(px_per_mm: float | None, calibration: Path | None) -> float:
    """px/mm from exactly one of a flag or a JSON calibration file `{"px_per_mm": 136.33}`."""
    if (px_per_mm is None) == (calibration is None):
        raise UsageError("give exactly one of --px-per-mm or --calibration FILE (the image scale)")
    if px_per_mm is not None:
        return px_per_mm
    assert calibration is not None
    try:
        data = json.loads(Path(calibration).read_text())
    except FileNotFoundError:
        raise UsageError(f"calibration file {str(calibration)!r}: not found") from None
    except (OSError, ValueError) as exc:  # ValueError: not JSON, or not UTF-8 text
        raise UsageError(f"calibration file {str(calibration)!r}: not readable JSON: {exc}") from exc
    value = data.get("px_per_mm") if isinstance(data, dict) else None
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value) \
            or value <= 0:
        raise UsageError(f"calibration file {str(calibration)!r}: 'px_per_mm': expected a positive number, "
                         f"got {value!r}")
    return float(value)


class OpenCVCamera:
    """One cv2.VideoCapture with connect/disconnect, blocking `read()` and a background `read_latest()`."""

    def __init__(self, config: OpenCVCameraConfig) -> None:
        self.config = config
        self._cap: cv2.VideoCapture | None = None
        self._lock = threading.Lock()
        self._latest: tuple[np.ndarray, float] | None = None
        self._new_frame = threading.Event()
        self._stop_reader = threading.Event()
        self._reader: threading.Thread | None = None
        self.actual_fps: float | None = None
        self.actual_size: tuple[int, int] | None = None
        self.bad_frames = 0  # frames the background reader skipped (see the module)
        self._converted_kinds: set[str] = set()
        self._warn_bad = RateLimitedLog(_log)

    def __repr__(self) -> str:
        return f"OpenCVCamera({self.config.source!r})"

    @property
    def is_file(self) -> bool:
        """Whether the source is a video file (an existing path), not a device index or a pipeline."""
        source = self.config.source
        return isinstance(source, str) and Path(source).is_file()

    @property
    def is_connected(self) -> bool:
        """Whether the capture is open."""
        return self._cap is not None and self._cap.isOpened()

    def connect(self) -> None:
        """Open the source, apply fps/size if configured and read them back; raise DeviceError if refused."""
        if self.is_connected:
            raise DeviceError(f"{self} is already connected")
        cap = cv2.VideoCapture(self.config.source, self.config.backend)
        if not cap.isOpened():
            cap.release()
            raise DeviceError(f"{self}: cannot open source {self.config.source!r} "
                              f"(no such device index, file, or pipeline)")
        try:
            self._apply_settings(cap)
        except DeviceError:
            cap.release()
            raise
        self._cap = cap
        fps = cap.get(cv2.CAP_PROP_FPS)
        self.actual_fps = float(fps) if math.isfinite(fps) and fps > 0 else None
        self.actual_size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        _log.info("camera connected", source=str(self.config.source), fps=self.actual_fps,
                  size=self.actual_size)

    def _apply_settings(self, cap: cv2.VideoCapture) -> None:
        cfg = self.config
        if cfg.width is not None:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, cfg.width)
            actual_width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH))
            if actual_width != cfg.width:
                raise DeviceError(f"{self} failed to set width={cfg.width} ({actual_width=}).")
        if cfg.height is not None:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, cfg.height)
            actual_height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
            if actual_height != cfg.height:
                raise DeviceError(f"{self} failed to set height={cfg.height} ({actual_height=}).")
        if cfg.fps is not None:
            cap.set(cv2.CAP_PROP_FPS, cfg.fps)
            actual_fps = float(cap.get(cv2.CAP_PROP_FPS))
            if not math.isclose(actual_fps, cfg.fps, rel_tol=1e-3):
                raise DeviceError(f"{self} failed to set fps={cfg.fps} ({actual_fps=}).")

    def read(self) -> np.ndarray:
        """Block for the next frame, in the configured encoding (bgr8 HxWx3 or mono8 HxW, uint8).

        Raises:
            EndOfFileError: a video-file source has no more frames.
            DeviceError: the device gave no frame (dropped, not connected).
            BadFrameError: it gave one that cannot be converted (see the module); the next may be fine.
        """
        if self._cap is None:
            raise DeviceError(f"{self} is not connected: call connect() first")
        ok, image = self._cap.read()
        if not ok or image is None:
            if self.is_file:
                raise EndOfFileError(f"{self}: end of file")
            raise DeviceError(f"{self}: read failed (device dropped or end of file)")
        try:
            return to_encoding(image, self.config.encoding, self._note_conversion)
        except BadFrameError as exc:
            raise BadFrameError(f"{self}: {exc}") from None

    def _note_conversion(self, kind: str) -> None:
        if kind not in self._converted_kinds:
            self._converted_kinds.add(kind)
            _log.info("camera frames converted", source=str(self.config.source), source_format=kind,
                      encoding=self.config.encoding)

    def start_reader(self) -> None:
        """Start a daemon thread that keeps the newest frame for `read_latest`/`async_read`."""
        if self._reader is not None:
            return
        self._stop_reader.clear()
        self._reader = threading.Thread(target=self._read_loop, name=f"{self}-reader", daemon=True)
        self._reader.start()

    def _read_loop(self) -> None:
        while not self._stop_reader.is_set():
            try:
                image = self.read()
            except BadFrameError as exc:
                self.bad_frames += 1
                self._warn_bad.warning("camera frame skipped", source=str(self.config.source), error=str(exc),
                                       bad_frames=self.bad_frames)
                continue
            except DeviceError as exc:
                _log.warning("camera reader stopped", source=str(self.config.source), error=str(exc))
                return
            with self._lock:
                self._latest = (image, time.time())
            self._new_frame.set()

    def read_latest(self) -> tuple[np.ndarray, float]:
        """The newest frame from the reader thread and its wall-clock stamp (s); does not block."""
        with self._lock:
            if self._latest is None:
                raise DeviceError(f"{self}: no frame yet (start_reader() and wait for the first frame)")
            return self._latest

    def async_read(self, timeout_s: float) -> np.ndarray:
        """Block until the reader thread delivers a frame newer than the last call; DeviceError on timeout."""
        if not self._new_frame.wait(timeout_s):
            raise DeviceError(f"{self}: no new frame within {timeout_s:g} s")
        self._new_frame.clear()
        return self.read_latest()[0]

    def disconnect(self) -> None:
        """Stop the reader thread (joined with a timeout) and release the capture; safe to call twice."""
        self._stop_reader.set()
        if self._reader is not None:
            self._reader.join(timeout=2.0)
            self._reader = None
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def __enter__(self) -> OpenCVCamera:
        self.connect()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.disconnect()


@dataclass(frozen=True, kw_only=True)
class Backoff:
    """Reconnection delays: `initial_s`, doubling up to `max_s`; `max_attempts` None retries forever."""

    initial_s: float = 0.1
    max_s: float = 2.0
    max_attempts: int | None = None

    def delay_s(self, attempt: int) -> float:
        """Delay before reconnection attempt number `attempt` (1-based)."""
        return float(min(self.max_s, self.initial_s * 2 ** (attempt - 1)))


class CameraPublisher:
    """Publish an OpenCV camera's frames on `keys.frame` and serve CameraInfo on `keys.camera_info`.

    A device or pipeline source publishes as fast as it delivers (at most `max_rate_hz`) and reconnects
    when it drops. A video-file source publishes at the file's frame rate (`max_rate_hz` instead, when
    given) and at the end of the file stops, or with `loop` starts it again (`seq` goes on counting).
    """

    def __init__(self, session: zenoh.Session, keys: Keys, camera: OpenCVCamera, *,
                 jpeg_quality: int | None = None, backoff: Backoff | None = None,
                 max_rate_hz: float | None = None, loop: bool = False) -> None:
        self.loop = loop
        self.loops = 0
        self.session = session
        self.keys = keys
        self.camera = camera
        self.jpeg_quality = jpeg_quality
        self.backoff = backoff or Backoff()
        self.max_rate_hz = max_rate_hz
        self.published = 0
        self.reconnects = 0
        self.bad_frames = 0  # read but not published: no conversion, or the codec refused it
        self.last_bad_frame = ""
        self._warn_bad = RateLimitedLog(_log)

    def camera_info(self) -> CameraInfo:
        """What the camera is now: actual size and rate (configured or 30 Hz when the device says none;
        a file: the rate its frames go out at)."""
        cfg = self.camera.config
        width, height = self.camera.actual_size or (cfg.width or 0, cfg.height or 0)
        fps = self._file_rate_hz() if self.camera.is_file else self.camera.actual_fps or cfg.fps or 30.0
        if width < 1 or height < 1:
            raise DeviceError(f"{self.camera}: size unknown (not connected yet)")
        return CameraInfo(width=width, height=height, px_per_mm=cfg.px_per_mm, frame_rate_hz=fps,
                          name=cfg.name)

    def _file_rate_hz(self) -> float:
        """The rate a file source's frames go out at: `max_rate_hz` when given, else the file's own
        frame rate (30 Hz when the file states none)."""
        return self.max_rate_hz or self.camera.actual_fps or self.camera.config.fps or 30.0

    def _period_s(self) -> float:
        """Seconds between published frames: a file's own pace, a device's rate cap, or 0 (no wait)."""
        if self.camera.is_file:
            return 1.0 / self._file_rate_hz()
        return 1.0 / self.max_rate_hz if self.max_rate_hz else 0.0

    def run(self, stop: threading.Event, max_frames: int | None = None,
            on_ready: Callable[[], None] | None = None) -> int:
        """Publish until `stop` is set, `max_frames` are out, or a file source ends (without `loop`);
        blocks. Returns the frames published. `on_ready` runs once the source is open and camera info is
        served (the driver prints its `ready` line then, not before a source that may not exist).

        A bad frame (see the module) is counted in `bad_frames` and skipped; it never ends the run.

        Raises:
            DeviceError: the first connection fails, reconnection gave up after `max_attempts`, or a
                looping file cannot be reopened.
        """
        self.camera.connect()
        queryable = serve(self.session, self.keys.camera_info, self.camera_info)
        publisher = TypedPublisher(self.session, self.keys.frame)
        if on_ready is not None:
            on_ready()
        period_s = self._period_s()
        next_s = time.monotonic()
        try:
            while not stop.is_set() and (max_frames is None or self.published < max_frames):
                try:
                    image = self.camera.read()
                except BadFrameError as exc:
                    self._skip(exc)
                    continue
                except EndOfFileError:
                    if not self._rewind():
                        break
                    continue
                except DeviceError as exc:
                    _log.warning("camera dropped", source=str(self.camera.config.source), error=str(exc))
                    if not self._reconnect(stop):
                        break
                    continue
                height, width = image.shape[:2]
                frame = Frame(seq=self.published, stamp_s=time.time(), width=width, height=height,
                              encoding=self.camera.config.encoding, px_per_mm=self.camera.config.px_per_mm,
                              image=image)
                try:
                    publisher.put(frame, jpeg_quality=self.jpeg_quality)
                except WireError as exc:
                    self._skip(exc)
                    continue
                self.published += 1
                if period_s:  # a file's pace or a rate cap (a file reads as fast as it decodes)
                    next_s = max(next_s + period_s, time.monotonic())
                    stop.wait(next_s - time.monotonic())
        finally:
            publisher.close()
            queryable.undeclare()
            self.camera.disconnect()
            _log.info("camera publisher stopped", source=str(self.camera.config.source),
                      published=self.published, reconnects=self.reconnects, bad_frames=self.bad_frames)
        return self.published

    def _rewind(self) -> bool:
        """End of a file source: True after reopening it (`loop`), False to stop (logged either way).

        Raises:
            DeviceError: the file cannot be opened again.
        """
        source = str(self.camera.config.source)
        if not self.loop:
            _log.info("camera end of file: stopping (pass --loop to play it again)", source=source,
                      published=self.published)
            return False
        self.camera.disconnect()
        self.camera.connect()
        self.loops += 1
        _log.info("camera looped", source=source, loops=self.loops, published=self.published)
        return True

    def _skip(self, exc: Exception) -> None:
        """Count a frame that could not be published and go on with the next (a warning at most each second)."""
        self.bad_frames += 1
        self.last_bad_frame = str(exc)
        self._warn_bad.warning("camera frame skipped", source=str(self.camera.config.source), error=str(exc),
                               bad_frames=self.bad_frames)

    def _reconnect(self, stop: threading.Event) -> bool:
        """Reopen the device with back-off; False when stopped first; DeviceError after max attempts."""
        self.camera.disconnect()
        attempt = 0
        while not stop.is_set():
            attempt += 1
            if self.backoff.max_attempts is not None and attempt > self.backoff.max_attempts:
                raise DeviceError(
                    f"{self.camera}: gave up reconnecting after {self.backoff.max_attempts} attempts")
            delay_s = self.backoff.delay_s(attempt)
            _log.warning("camera reconnecting", source=str(self.camera.config.source), attempt=attempt,
                         delay_s=delay_s)
            if stop.wait(delay_s):
                return False
            try:
                self.camera.connect()
            except DeviceError as exc:
                _log.warning("camera reconnect failed", source=str(self.camera.config.source),
                             attempt=attempt, error=str(exc))
                continue
            self.reconnects += 1
            _log.info("camera reconnected", source=str(self.camera.config.source), attempt=attempt,
                      reconnects=self.reconnects)
            return True
        return False
