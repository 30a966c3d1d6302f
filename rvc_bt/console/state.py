"""What the web console knows about the trial it watches: the newest frame (JPEG-encoded lazily, once per
frame), the newest tree snapshot, the robot's mode, the e-stop latch, and a per-trial history of the
detector scores and the tip track for the plots and the trajectory overlay.

Zenoh callbacks write here (any thread); HTTP handlers read and block on it. Nothing here talks to Zenoh
or HTTP, so it is tested on its own.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from rvc_bt.transport.codec import EStop, Frame, RobotState

JPEG_QUALITY = 85
SCORE_KEYS = ("ncc_drop", "ncc_score", "p_puncture")


@dataclass(frozen=True)
class FrameInfo:
    """Header of the newest frame (the page maps clicks through `width`/`height`)."""

    seq: int
    stamp_s: float
    width: int
    height: int
    px_per_mm: float


def _finite(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    out = float(value)
    return out if math.isfinite(out) else None


def _pixel(value: Any) -> list[float] | None:
    if not isinstance(value, list | tuple) or len(value) != 2:
        return None
    u, v = _finite(value[0]), _finite(value[1])
    return None if u is None or v is None else [u, v]


class ConsoleState:
    """Thread-safe latest-values store with a version counter that HTTP streams wait on."""

    def __init__(self, history_points: int = 3000) -> None:
        self._cond = threading.Condition()
        self._frame: Frame | None = None
        self._frame_received_s: float | None = None
        self._jpeg: tuple[int, bytes] | None = None  # (seq, bytes) of the newest encoded frame
        self._jpeg_lock = threading.Lock()
        self._snapshot: dict[str, Any] | None = None
        self._snapshot_received_s: float | None = None  # monotonic: the page tells a stalled trial by it
        self._robot: RobotState | None = None
        self._estop: EStop | None = None
        self._history: deque[dict[str, Any]] = deque(maxlen=history_points)
        self._history_base = 0  # index of the first point still held (for incremental readers)
        self._trial_id: str | None = None
        self._last_goal: dict[str, Any] | None = None
        self.version = 0  # bumped on every change but frames
        self.frames_received = 0

    # --------------------------------------------------------------------------------------- writers

    def on_frame(self, frame: Frame) -> None:
        """Keep the newest frame (no encoding here: Zenoh's thread must stay quick)."""
        with self._cond:
            self._frame = frame
            self._frame_received_s = time.monotonic()
            self.frames_received += 1
            self._cond.notify_all()

    def on_snapshot(self, data: dict[str, Any]) -> None:
        """Keep the snapshot; append its scores and tip to the history (reset when the trial changes)."""
        with self._cond:
            trial = data.get("trial_id")
            if trial != self._trial_id:
                self._history_base += len(self._history)
                self._history.clear()
                self._trial_id = trial if isinstance(trial, str) else None
            self._snapshot = data
            self._snapshot_received_s = time.monotonic()
            raw = data.get("entries")
            entries: dict[str, Any] = raw if isinstance(raw, dict) else {}
            stamp = _finite(data.get("stamp_s"))
            if stamp is not None and (not self._history or stamp > self._history[-1]["t"]):
                point: dict[str, Any] = {"t": stamp, "tip": _pixel(entries.get("tip_px"))}
                for key in SCORE_KEYS:
                    point[key] = _finite(entries.get(key))
                if len(self._history) == self._history.maxlen:
                    self._history_base += 1
                self._history.append(point)
            self.version += 1
            self._cond.notify_all()

    def on_robot_state(self, state: RobotState) -> None:
        """Keep the robot state; a mode change wakes the event streams."""
        with self._cond:
            changed = self._robot is None or self._robot.mode != state.mode
            self._robot = state
            if changed:
                self.version += 1
                self._cond.notify_all()

    def on_estop(self, estop: EStop) -> None:
        """Keep the newest e-stop message seen on the bus (from anyone)."""
        with self._cond:
            self._estop = estop
            self.version += 1
            self._cond.notify_all()

    def on_goal_sent(self, u_px: float, v_px: float, stamp_s: float) -> None:
        """Remember the goal this console published last (shown until the tree reports its own)."""
        with self._cond:
            self._last_goal = {"u_px": u_px, "v_px": v_px, "stamp_s": stamp_s}
            self.version += 1
            self._cond.notify_all()

    # --------------------------------------------------------------------------------------- readers

    def frame_info(self) -> FrameInfo | None:
        """Header of the newest frame, or None before the first one."""
        with self._cond:
            f = self._frame
        return None if f is None else FrameInfo(f.seq, f.stamp_s, f.width, f.height, f.px_per_mm)

    def jpeg(self) -> tuple[int, bytes] | None:
        """The newest frame as JPEG, encoded at most once per frame; None before the first frame."""
        with self._cond:
            frame = self._frame
        if frame is None:
            return None
        with self._jpeg_lock:
            if self._jpeg is not None and self._jpeg[0] == frame.seq:
                return self._jpeg
            image = np.ascontiguousarray(frame.image)
            ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
            if not ok:
                return self._jpeg
            self._jpeg = (frame.seq, buf.tobytes())
            return self._jpeg

    def wait_frame(self, after_seq: int, timeout_s: float) -> int | None:
        """Block until a frame other than `after_seq` is held; its seq, or None on timeout."""
        with self._cond:
            self._cond.wait_for(lambda: self._frame is not None and self._frame.seq != after_seq, timeout_s)
            return None if self._frame is None or self._frame.seq == after_seq else self._frame.seq

    def wait_change(self, after_version: int, timeout_s: float) -> int:
        """Block until `version` differs from `after_version` (or timeout); the current version."""
        with self._cond:
            self._cond.wait_for(lambda: self.version != after_version, timeout_s)
            return self.version

    def history_since(self, index: int) -> tuple[int, list[dict[str, Any]], bool]:
        """Points from absolute index `index` on: (next index, points, reset) — reset means start over."""
        with self._cond:
            reset = index < self._history_base or index > self._history_base + len(self._history)
            start = 0 if reset else index - self._history_base
            points = list(self._history)[start:]
            return self._history_base + len(self._history), points, reset

    def status(self) -> dict[str, Any]:
        """Everything but frames and history, JSON-ready: what the page's side panels show.

        `snapshot_age_s` (seconds since the newest snapshot arrived) lets the page say a trial stalled or
        ended when the executive stops publishing without a final `ended` snapshot.
        """
        with self._cond:
            frame, snapshot, robot, estop = self._frame, self._snapshot, self._robot, self._estop
            now = time.monotonic()
            age = None if self._frame_received_s is None else now - self._frame_received_s
            snapshot_age = None if self._snapshot_received_s is None else now - self._snapshot_received_s
            out: dict[str, Any] = {
                "frame": None if frame is None else {
                    "seq": frame.seq, "stamp_s": frame.stamp_s, "width": frame.width, "height": frame.height,
                    "px_per_mm": frame.px_per_mm, "age_s": age},
                "frames_received": self.frames_received,
                "snapshot": snapshot,
                "snapshot_age_s": snapshot_age,
                "robot": None if robot is None else {"mode": robot.mode, "stamp_s": robot.stamp_s,
                                                     "seq": robot.seq},
                "estop": None if estop is None else {"engaged": estop.engaged, "source": estop.source,
                                                     "stamp_s": estop.stamp_s},
                "goal_sent": self._last_goal,
                "version": self.version,
            }
        return out
