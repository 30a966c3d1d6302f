"""`bench_latency`: frame arrival → command published, inside one executive process, with and without a
puncture-CNN inference in the tick.

`LatencyProbe` stamps each frame as it arrives, first thing in the executive's frame subscriber
(`TypedSubscriber.on_arrival`, before the payload is copied or decoded: a second subscriber's callback
could run after the executive had already woken on the frame, and stamp it late), and ends the interval
at the stamp `RobotLink.flush` takes right after the command of the tick that first processed that frame
was published (`RobotLink.sent_perf_s`), read from the Executive's `on_tick` hook. Work the loop does
after the command (snapshot, hooks, GC) is therefore not counted, as the device no longer waits for it.
A tick ran the CNN when the puncture detector's `update` was called in it.
"""

from __future__ import annotations

import json
import struct
import threading
import time
from pathlib import Path
from typing import Any

from rvc_bt.errors import UsageError
from rvc_bt.stats import summarize
from rvc_bt.transport.codec import PREFIX_BYTES, RobotCommand, RobotState

_PREFIX = struct.Struct("<4sHHI")
_MAX_PENDING = 64  # frames stamped but not yet parsed (only grows if no tick runs)

# README "Frame→command latency": the targets are on the p99, without and with a CNN inference in the tick.
P99_TARGET_MS = {"frame_to_command_ms": 5.0, "frame_to_command_cnn_ms": 25.0}


class _CountedDetector:
    """Delegates to the puncture detector and counts `update` calls (one per CNN inference)."""

    def __init__(self, inner: Any) -> None:
        self._inner = inner
        self.calls = 0

    def update(self, *args: Any, **kwargs: Any) -> Any:
        self.calls += 1
        return self._inner.update(*args, **kwargs)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


class LatencyProbe:
    """Collects frame→command latencies (ms); attach with `probe.attach(link, context, trial_id)`."""

    def __init__(self) -> None:
        self.plain_ms: list[float] = []
        self.cnn_ms: list[float] = []
        self._arrivals: dict[int, float] = {}  # frame seq → first arrival (perf_counter); main thread only
        self._pending: list[tuple[float, Any]] = []  # (arrival, payload) from the Zenoh thread, not yet parsed
        self._lock = threading.Lock()
        self._frames: Any = None  # the link's frame subscriber whose on_arrival this probe set
        self._context: Any = None
        self._counter: _CountedDetector | None = None
        self._last_seq = -1
        self._last_calls = 0

    def attach(self, link: Any, context: Any, _trial_id: str) -> Any:
        """The run_trial `attach` hook: stamp arrivals in the link's frame subscriber; return `on_tick`.

        Called once per trial: frame seqs start again with each trial's device, so what the last trial
        left (arrivals never matched to a tick) is forgotten here, or a new frame would match an old stamp.
        """
        with self._lock:
            self._pending = []
        self._arrivals = {}
        self._last_seq = -1
        self._last_calls = 0
        self._frames = link.frames
        link.frames.on_arrival = self._on_arrival
        self._context = context
        if context.puncture_detector is not None:
            self._counter = _CountedDetector(context.puncture_detector)
            context.puncture_detector = self._counter
        return self.on_tick

    def _on_arrival(self, arrived_perf_s: float, payload: Any) -> None:
        """Keep the stamp and the payload; reading its seq (a copy of the whole image) waits until after
        the command (`on_tick`), so the probe adds nothing to the path it measures."""
        with self._lock:
            self._pending.append((arrived_perf_s, payload))
            del self._pending[:-_MAX_PENDING]

    def _file_pending(self) -> None:
        """Parse the seqs of the frames stamped so far; the first arrival of a seq counts (an idle device
        repeats its last frame with the same seq)."""
        with self._lock:
            pending, self._pending = self._pending, []
        for arrived, payload in pending:
            data = payload.to_bytes()
            try:
                header_len = _PREFIX.unpack_from(data, 0)[3]
                seq = int(json.loads(data[PREFIX_BYTES:PREFIX_BYTES + header_len])["seq"])
            except (struct.error, ValueError, KeyError, TypeError):
                continue
            self._arrivals.setdefault(seq, arrived)

    def on_tick(self, _tick: int, _state: RobotState, _command: RobotCommand | None, _entries: dict) -> None:
        """After each tick: if this tick processed a new frame, record arrival → its command's publication."""
        now = time.perf_counter()
        robot = getattr(self._context, "robot", None)
        sent = getattr(robot, "sent_perf_s", None)
        end = sent if sent is not None else now
        frame = self._context.perception.frame if self._context is not None else None
        calls = self._counter.calls if self._counter is not None else 0
        cnn = calls > self._last_calls
        self._last_calls = calls
        self._file_pending()
        if frame is None or frame.seq == self._last_seq:
            return
        self._last_seq = frame.seq
        arrived = self._arrivals.pop(frame.seq, None)
        if arrived is not None:
            (self.cnn_ms if cnn else self.plain_ms).append((end - arrived) * 1e3)

    def close(self) -> None:
        if self._frames is not None:
            self._frames.on_arrival = None
            self._frames = None

    def summary(self) -> dict[str, Any]:
        return {"frame_to_command_ms": summarize(self.plain_ms), "frame_to_command_cnn_ms": summarize(self.cnn_ms)}


def bench_latency(seed: int, tree: Path, trials: int = 1) -> dict[str, Any]:
    """Run `trials` lockstep trials in this process with a LatencyProbe attached; p50/p99 with and without CNN.

    Needs `TrialOptions.attach` (the hook `run_trial` calls before the loop; see docs/recording.md).
    """
    from rvc_bt.executive.session import TrialOptions, run_trial
    from rvc_bt.tree.load import load_tree

    if trials < 1:
        raise UsageError(f"bench latency: --trials must be >= 1, got {trials}")
    probe = LatencyProbe()
    loaded = load_tree(tree, [])
    started = time.monotonic()
    outcomes = []
    try:
        for i in range(trials):
            options = TrialOptions(tree=loaded if i == 0 else load_tree(tree, []), seed=seed + i)
            options.attach = probe.attach
            outcomes.append(run_trial(options).outcome.status)
            probe.close()
    finally:
        probe.close()
    out = probe.summary()
    out.update({"trials": trials, "seed": seed, "tree": str(tree), "outcomes": outcomes,
                "wall_s": time.monotonic() - started})
    return out


def latency_verdict(summary: dict[str, Any]) -> dict[str, Any]:
    """Each statistic's p99 against its target (`P99_TARGET_MS`), for a `bench_latency` summary.

    Returns `targets` ({statistic: {p99_ms, target_p99_ms, met}}; met is None when it has no samples, e.g. a
    tree without the puncture detector has no CNN ticks), `target_met` (every statistic with samples met
    its target; None when none has samples) and `samples` (the number of latencies measured in all).
    """
    targets: dict[str, dict[str, Any]] = {}
    for key, target_ms in P99_TARGET_MS.items():
        stat = summary.get(key) or {}
        p99 = stat.get("p99") if stat.get("n") else None
        targets[key] = {"p99_ms": p99, "target_p99_ms": target_ms, "met": None if p99 is None else p99 <= target_ms}
    verdicts = [t["met"] for t in targets.values() if t["met"] is not None]
    samples = sum(int((summary.get(key) or {}).get("n") or 0) for key in P99_TARGET_MS)
    return {"targets": targets, "target_met": all(verdicts) if verdicts else None, "samples": samples}
