"""The MCAP trial recorder: frames, robot state and commands, snapshots, detector scores, events, logs, truth.

`TrialRecorder` subscribes on the executive's Zenoh session to frames, tree snapshots, the e-stop and (with
the simulator) the truth key, and takes state, command and entries from the executive's `on_tick` hook.
A message that carries a device stamp is logged at it (states, frames, truth, snapshots, events); log lines
and e-stops at the latest robot state's stamp (simulated seconds in lockstep: one trial clock). All
writing happens on one background thread fed by a queue, so neither the Zenoh threads nor the control loop
wait on JPEG encoding or the disk. The file is flushed (chunk closed and written) every `flush_period_s`,
so a crash, a SIGKILL or a lost device leaves a readable file with everything up to the last flush;
`close()` (or interpreter exit) writes the summary and footer.
"""

from __future__ import annotations

import atexit
import base64
import contextlib
import json
import queue
import struct
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import cv2
import numpy as np
import zenoh
from mcap.writer import CompressionType, Writer

from rvc_bt.errors import UsageError
from rvc_bt.log import get_logger
from rvc_bt.recording.log_capture import LogCapture
from rvc_bt.recording.schemas import (
    MESSAGE_ENCODING,
    RECORDING_VERSION,
    SCHEMA_ENCODING,
    TOPICS,
    foxglove_time,
    pose_in_frame,
    schema_bytes,
)
from rvc_bt.summary_file import strict_json
from rvc_bt.transport.codec import PREFIX_BYTES, EStop, Frame, JsonMessage, RobotCommand, RobotState, decode
from rvc_bt.transport.keys import Keys

_log = get_logger("recording")
_PREFIX = struct.Struct("<4sHHI")
_STOP = object()
_SCORE_KEYS = ("tip_px", "tip_confidence", "ncc_score", "ncc_drop", "p_puncture")


def _ns(stamp_s: float) -> int:
    return max(0, round(stamp_s * 1e9))


def _open_for_writing(path: Path) -> BinaryIO:
    """Create `path`'s folders and open it for writing; a path that cannot be written is a UsageError naming
    it (the commands check it before a trial starts; this covers callers that do not)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        return open(path, "wb")  # closed in TrialRecorder.close()
    except OSError as exc:
        raise UsageError(f"recorder: cannot write {path}: {exc.strerror or exc}") from None


class TrialRecorder:
    """Record one trial to an MCAP file; use as `on_tick` of the Executive, then `close()` (idempotent).

    Args:
        path: the .mcap file to write (parent folders are created).
        session: the executive's Zenoh session to subscribe on, or None to feed the recorder by hand
            (`record_frame`, `record_snapshot`, `record_truth`).
        keys: the system's keys (`link.keys`).
        meta: what was run (tree, seed, trial_id, px_per_mm, ...): JSON-ready, stored as MCAP metadata and
            on `/rvc/meta`.
        tip_position: optional `q -> tip position (m)` (e.g. from the RobotModel) to record the kinematic
            tip on `/rvc/robot/tip_pose`, so reports work without the simulator's truth.
        capture_logs: copy structlog lines into `/rvc/log` while recording.
    """

    def __init__(self, path: str | Path, session: zenoh.Session | None, keys: Keys, meta: dict[str, Any],
                 *, tip_position: Callable[[np.ndarray], np.ndarray] | None = None, flush_period_s: float = 0.5,
                 jpeg_quality: int = 85, chunk_size_bytes: int = 512 * 1024, capture_logs: bool = True) -> None:
        if not 1 <= jpeg_quality <= 100:
            raise UsageError(f"recorder: jpeg_quality must be in 1..100, got {jpeg_quality}")
        self.path = Path(path)
        self.meta = {"version": RECORDING_VERSION, **meta}
        self.tip_position = tip_position
        self.flush_period_s = flush_period_s
        self.jpeg_quality = jpeg_quality
        self.written = 0
        self.errors = 0
        self.last_error = ""
        self._file: BinaryIO = _open_for_writing(self.path)
        self._writer = Writer(self._file, chunk_size=chunk_size_bytes, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library="rvc-bt")
        self._channels: dict[str, int] = {}
        for topic, schema in TOPICS.items():
            schema_id = self._writer.register_schema(schema["title"], SCHEMA_ENCODING, schema_bytes(schema))
            self._channels[topic] = self._writer.register_channel(topic, MESSAGE_ENCODING, schema_id)
        self._writer.add_metadata("trial", {k: json.dumps(v) if not isinstance(v, str) else v
                                            for k, v in self.meta.items()})
        self._queue: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._clock_ns = 0
        self._seen_stamps: set[str] = set()
        self._frame_seqs: set[int] = set()  # written frames: the simulator repeats the current one while idle
        self.repeated_frames = 0
        self._last_estop: tuple[bool, str] | None = None  # (engaged, source) of the last e-stop recorded
        self._closed = False
        self._close_lock = threading.Lock()
        self._put("/rvc/meta", 0, self.meta)
        self._thread = threading.Thread(target=self._drain, name="trial-recorder", daemon=True)
        self._thread.start()
        self._subs: list[Any] = []
        if session is not None:
            self._subs = [session.declare_subscriber(keys.frame, self._on_frame_sample),
                          session.declare_subscriber(keys.bt_snapshot, self._on_snapshot_sample),
                          session.declare_subscriber(keys.sim_truth, self._on_truth_sample),
                          session.declare_subscriber(keys.estop, self._on_estop_sample)]
        self._logs = LogCapture(self.log) if capture_logs else None
        atexit.register(self.close)

    # ------------------------------------------------------------------ inputs (any thread)

    def on_tick(self, tick: int, state: RobotState, command: RobotCommand | None, entries: dict[str, Any]) -> None:
        """The Executive's hook: state, the command sent, perception scores and entries of one tick."""
        ns = _ns(state.stamp_s)
        self._clock_ns = max(self._clock_ns, ns)
        tip = None
        if self.tip_position is not None:
            try:
                tip = [float(v) for v in self.tip_position(np.asarray(state.q, dtype=float))]
            except Exception as exc:  # a model fault must not end the trial; the file says so
                self._fault(f"tip_position: {exc!r}")
        self._put("/rvc/robot/state", ns, {"tick": tick, "seq": state.seq, "stamp_s": state.stamp_s,
                                           "q": list(state.q), "dq": list(state.dq), "mode": state.mode,
                                           "tip_m": tip})
        if tip is not None:
            self._put("/rvc/robot/tip_pose", ns, pose_in_frame(state.stamp_s, tip))
        if command is not None:
            self._put("/rvc/robot/command", ns, {"tick": tick, "seq": command.seq, "stamp_s": command.stamp_s,
                                                 "deadline_s": command.deadline_s, "dq": list(command.dq)})
        scores = {k: entries.get(k) for k in _SCORE_KEYS}
        self._put("/rvc/perception/scores", ns, {"tick": tick, "stamp_s": state.stamp_s, **scores})
        self._put("/rvc/bt/entries", ns, {"tick": tick, "stamp_s": state.stamp_s, "entries": entries})
        for key, value in entries.items():  # e.g. contact_stamp_s appears when the tree detects contact
            if key.endswith("_stamp_s") and key not in self._seen_stamps and isinstance(value, int | float):
                self._seen_stamps.add(key)
                self.event(key.removesuffix("_stamp_s"), float(value), "executive", {"tick": tick})

    def record_frame(self, frame: Frame) -> None:
        """Record one camera frame (JPEG on `/rvc/camera/frame`, its header beside it)."""
        self._queue.put(("frame", frame))

    def record_snapshot(self, data: dict[str, Any]) -> None:
        """Record one tree snapshot (the `data` of the snapshot JsonMessage)."""
        self._put("/rvc/bt/snapshot", _ns(float(data.get("stamp_s", 0.0))), data)

    def record_truth(self, data: dict[str, Any]) -> None:
        """Record one simulator truth record, its tip pose and its events."""
        for message in _truth_messages(data):
            self._put(*message)

    def event(self, kind: str, stamp_s: float, source: str, detail: dict[str, Any] | None = None) -> None:
        """Record an event (`/rvc/events`): e.g. a true contact (sim), a detection (executive), the trial end."""
        self._put(*_event_message(kind, stamp_s, source, detail))

    def record_estop(self, estop: EStop, clock_ns: int | None = None) -> None:
        """Record an e-stop engaged or released (an `estop` / `estop_released` event and a log line).

        Args:
            estop: the message as sent on the e-stop key (the console's Abort is one, source "console:abort").
            clock_ns: the trial clock when it arrived (default: now, the latest robot state's stamp).
        """
        self._queue.put(("estop", estop, self._clock_ns if clock_ns is None else clock_ns))

    def log(self, level: int, message: str, name: str) -> None:
        """Record a log line as foxglove.Log (level 1 debug .. 5 fatal), stamped with the trial clock (its
        `timestamp` and its log time alike, so Foxglove's Log panel lines up with every other topic)."""
        self._put("/rvc/log", self._clock_ns, _log_message(self._clock_ns, level, message, name))

    # ------------------------------------------------------------------ Zenoh callbacks (Zenoh threads)

    def _on_frame_sample(self, sample: zenoh.Sample) -> None:
        self._queue.put(("frame_payload", sample.payload.to_bytes()))

    def _on_snapshot_sample(self, sample: zenoh.Sample) -> None:
        self._queue.put(("json", "/rvc/bt/snapshot", sample.payload.to_bytes()))

    def _on_truth_sample(self, sample: zenoh.Sample) -> None:
        self._queue.put(("json", "/rvc/sim/truth", sample.payload.to_bytes()))

    def _on_estop_sample(self, sample: zenoh.Sample) -> None:
        # The trial clock is read here, on arrival: by the time the writer thread decodes it, ticks have passed.
        self._queue.put(("estop_payload", sample.payload.to_bytes(), self._clock_ns))

    # ------------------------------------------------------------------ the writer thread

    def _put(self, topic: str, log_time_ns: int, data: dict[str, Any]) -> None:
        self._queue.put(("msg", topic, log_time_ns, data))

    def _fault(self, text: str) -> None:
        self.errors += 1
        if self.errors <= 3 or self.errors % 100 == 0:
            self.last_error = text
            _log.warning("recording_error", path=str(self.path), error=text, errors=self.errors)

    def _drain(self) -> None:
        last_flush = time.monotonic()
        while True:
            try:
                item = self._queue.get(timeout=self.flush_period_s)
            except queue.Empty:
                item = None
            if item is _STOP:
                return
            if item is not None:
                try:
                    self._handle(item)
                except Exception as exc:  # never let one bad message stop the recording
                    self._fault(f"{item[0]}: {exc!r}")
            if time.monotonic() - last_flush >= self.flush_period_s:
                last_flush = time.monotonic()
                try:
                    self._writer.flush()
                except Exception as exc:
                    self._fault(f"flush: {exc!r}")

    def _handle(self, item: tuple[Any, ...]) -> None:
        kind = item[0]
        if kind == "msg":
            _, topic, ns, data = item
            self._write(topic, ns, data)
        elif kind == "json":
            _, topic, payload = item
            message = decode(payload, JsonMessage)
            if isinstance(message, JsonMessage):  # written here, not re-queued: close() may be waiting
                if topic == "/rvc/sim/truth" and message.kind == "truth":
                    for args in _truth_messages(message.data):
                        self._write(*args)
                elif topic == "/rvc/bt/snapshot":
                    self._write(topic, _ns(float(message.data.get("stamp_s", 0.0))), message.data)
            else:
                self._fault(f"{topic}: {message}")
        elif kind == "frame_payload":
            self._write_frame_payload(item[1])
        elif kind == "frame":
            self._write_frame(item[1])
        elif kind == "estop_payload":
            self._write_estop_payload(item[1], item[2])
        elif kind == "estop":
            self._write_estop(item[1], item[2])

    def _write_estop_payload(self, payload: bytes, clock_ns: int) -> None:
        estop = decode(payload, EStop)
        if isinstance(estop, EStop):
            self._write_estop(estop, clock_ns)
        else:
            self._fault(f"estop: {estop}")

    def _write_estop(self, estop: EStop, clock_ns: int) -> None:
        """Write an e-stop change as an event and a log line; repeats are left out (`rvc-bt estop` resends
        every 0.2 s until the robot confirms), a change of state or of source is not."""
        if self._last_estop == (estop.engaged, estop.source):
            return
        self._last_estop = (estop.engaged, estop.source)
        kind = "estop" if estop.engaged else "estop_released"
        stamp_s = clock_ns / 1e9
        self._write(*_event_message(kind, stamp_s, estop.source,
                                    {"engaged": estop.engaged, "sent_wall_stamp_s": estop.stamp_s}))
        text = f"{'e-stop engaged' if estop.engaged else 'e-stop released'} source={estop.source}"
        self._write("/rvc/log", clock_ns, _log_message(clock_ns, 3 if estop.engaged else 2, text, "estop"))

    def _write(self, topic: str, log_time_ns: int, data: dict[str, Any]) -> None:
        try:
            text = json.dumps(data, separators=(",", ":"), allow_nan=False, default=_json_default)
        except ValueError:  # NaN/inf somewhere: JSON has no such numbers, Foxglove would reject the message
            text = json.dumps(strict_json(data), separators=(",", ":"), allow_nan=False, default=_json_default)
        payload = text.encode()
        self._writer.add_message(self._channels[topic], log_time=log_time_ns, data=payload,
                                 publish_time=log_time_ns)
        self.written += 1

    def _write_frame_payload(self, payload: bytes) -> None:
        _magic, _version, _type, header_len = _PREFIX.unpack_from(payload, 0)
        header = json.loads(payload[PREFIX_BYTES:PREFIX_BYTES + header_len])
        if self._repeat(header.get("seq")):  # not worth decoding
            return
        if header.get("encoding") == "jpeg":  # already compressed on the wire: store the bytes as they are
            self._write_jpeg(header, payload[PREFIX_BYTES + header_len:])
            return
        frame = decode(payload, Frame)
        if isinstance(frame, Frame):
            self._write_frame(frame)
        else:
            self._fault(f"frame: {frame}")

    def _write_frame(self, frame: Frame) -> None:
        if self._repeat(frame.seq):  # not worth encoding
            return
        ok, buf = cv2.imencode(".jpg", frame.image, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise ValueError(f"frame {frame.seq}: OpenCV could not JPEG-encode {frame.image.shape}")
        header = {"seq": frame.seq, "stamp_s": frame.stamp_s, "width": frame.width, "height": frame.height,
                  "px_per_mm": frame.px_per_mm, "encoding": frame.encoding}
        self._write_jpeg(header, buf.tobytes())

    def _repeat(self, seq: Any) -> bool:
        """Whether frame `seq` was written already (an idle simulator republishes its frame); counted."""
        if seq in self._frame_seqs:
            self.repeated_frames += 1
            return True
        return False

    def _write_jpeg(self, header: dict[str, Any], jpeg: bytes) -> None:
        """Write a frame and its header (callers have left out repeats: `_repeat`)."""
        self._frame_seqs.add(int(header["seq"]))
        stamp = float(header["stamp_s"])
        ns = _ns(stamp)
        self._write("/rvc/camera/frame", ns, {"timestamp": foxglove_time(stamp), "frame_id": "microscope",
                                              "data": base64.b64encode(jpeg).decode("ascii"), "format": "jpeg"})
        self._write("/rvc/camera/frame_header", ns, {k: header.get(k) for k in
                                                     ("seq", "stamp_s", "width", "height", "px_per_mm",
                                                      "encoding")})

    # ------------------------------------------------------------------ end

    def close(self, outcome: dict[str, Any] | None = None) -> None:
        """Stop listening, write what is queued, the optional outcome event, summary and footer (blocks)."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        atexit.unregister(self.close)
        if self._logs is not None:
            self._logs.detach()
        for sub in self._subs:
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()
        if outcome is not None:
            self.event("trial_end", self._clock_ns / 1e9, "executive", outcome)
        self._queue.put(_STOP)
        self._thread.join(timeout=30.0)
        try:
            self._writer.finish()
        finally:
            self._file.close()
        _log.info("recording_closed", path=str(self.path), messages=self.written, errors=self.errors)

    def __enter__(self) -> TrialRecorder:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


def _truth_messages(data: dict[str, Any]) -> list[tuple[str, int, dict[str, Any]]]:
    stamp = float(data.get("stamp_s", 0.0))
    ns = _ns(stamp)
    out = [("/rvc/sim/truth", ns, data)]
    if data.get("tip_m") is not None:
        out.append(("/rvc/sim/tip_pose", ns, pose_in_frame(stamp, data["tip_m"])))
    for ev in data.get("events", []):
        out.append(_event_message(str(ev.get("type", "unknown")), float(ev.get("stamp_s", stamp)), "sim", ev))
    return out


def _log_message(clock_ns: int, level: int, message: str, name: str) -> dict[str, Any]:
    """A foxglove.Log line stamped with the trial clock (its `timestamp` as its log time)."""
    return {"timestamp": foxglove_time(clock_ns / 1e9), "level": level, "message": message, "name": name,
            "file": "", "line": 0}


def _event_message(kind: str, stamp_s: float, source: str,
                   detail: dict[str, Any] | None) -> tuple[str, int, dict[str, Any]]:
    return "/rvc/events", _ns(stamp_s), {"stamp_s": stamp_s, "type": kind, "source": source, "detail": detail or {}}


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, tuple | set):
        return list(value)
    return repr(value)
