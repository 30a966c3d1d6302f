"""LatencyProbe: a frame's first arrival counts (an idle device repeats its last frame), the interval ends
when the command went out (not when the hook runs), and CNN ticks are told apart. Real payloads (ZBytes of
our codec); the sample, link and context are small fakes of our own interfaces."""

from __future__ import annotations

import time
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
import zenoh

from rvc_bt.bench.latency import LatencyProbe
from rvc_bt.transport.codec import Frame, RobotState, encode


@dataclass
class FakeSample:
    payload: zenoh.ZBytes


def _frame(seq: int) -> Frame:
    return Frame(seq=seq, stamp_s=seq / 30.0, width=8, height=6, encoding="mono8", px_per_mm=136.33,
                 image=np.zeros((6, 8), np.uint8))


def _sample(seq: int | None) -> Any:
    return FakeSample(zenoh.ZBytes(b"not a frame" if seq is None else encode(_frame(seq))))


class FakeDetector:
    def update(self, *_a: Any) -> str:
        return "reading"


def _probe(detector: Any = None) -> tuple[LatencyProbe, SimpleNamespace]:
    probe = LatencyProbe()
    context = SimpleNamespace(robot=SimpleNamespace(sent_perf_s=None), perception=SimpleNamespace(frame=None),
                              puncture_detector=detector)
    probe._context = context  # as attach() does, without a Zenoh session
    if detector is not None:
        from rvc_bt.bench.latency import _CountedDetector

        probe._counter = _CountedDetector(detector)
        context.puncture_detector = probe._counter
    return probe, context


STATE = RobotState(seq=0, stamp_s=0.0, q=(0.0,), dq=(0.0,), mode="ok")


def test_the_interval_ends_when_the_command_was_sent_not_when_the_hook_runs() -> None:
    probe, context = _probe()
    probe._on_arrival(time.perf_counter(), _sample(3).payload)
    time.sleep(0.01)
    context.perception.frame = _frame(3)
    context.robot.sent_perf_s = time.perf_counter()
    time.sleep(0.05)  # snapshot and other post-command work
    probe.on_tick(1, STATE, None, {})
    assert len(probe.plain_ms) == 1
    assert 9.0 <= probe.plain_ms[0] < 40.0


def test_a_repeated_frame_does_not_restart_the_clock() -> None:
    probe, context = _probe()
    probe._on_arrival(time.perf_counter(), _sample(5).payload)
    time.sleep(0.03)
    # the device republishes its last frame while the executive is busy
    probe._on_arrival(time.perf_counter(), _sample(5).payload)
    context.perception.frame = _frame(5)
    context.robot.sent_perf_s = time.perf_counter()
    probe.on_tick(1, STATE, None, {})
    assert probe.plain_ms[0] >= 29.0


def test_each_frame_counts_once_and_ticks_without_a_new_frame_count_nothing() -> None:
    probe, context = _probe()
    probe._on_arrival(time.perf_counter(), _sample(1).payload)
    context.perception.frame = _frame(1)
    context.robot.sent_perf_s = time.perf_counter()
    probe.on_tick(1, STATE, None, {})
    probe.on_tick(2, STATE, None, {})  # same frame, next control step
    assert len(probe.plain_ms) == 1


def test_a_tick_that_ran_the_cnn_is_counted_apart() -> None:
    probe, context = _probe(FakeDetector())
    probe._on_arrival(time.perf_counter(), _sample(1).payload)
    context.perception.frame = _frame(1)
    context.puncture_detector.update(None, (0.0, 0.0))
    context.robot.sent_perf_s = time.perf_counter()
    probe.on_tick(1, STATE, None, {})
    assert (len(probe.plain_ms), len(probe.cnn_ms)) == (0, 1)


def test_a_malformed_payload_is_skipped() -> None:
    probe, context = _probe()
    probe._on_arrival(time.perf_counter(), _sample(None).payload)
    context.perception.frame = _frame(1)
    context.robot.sent_perf_s = time.perf_counter()
    probe.on_tick(1, STATE, None, {})
    assert probe.plain_ms == []


def test_unparsed_arrivals_are_bounded_when_no_tick_runs() -> None:
    probe, _ = _probe()
    for seq in range(100):
        probe._on_arrival(time.perf_counter(), _sample(seq).payload)
    assert len(probe._pending) <= 64


class FakeFrameSubscriber:
    """Our TypedSubscriber's arrival hook slot, as the probe uses it."""

    def __init__(self) -> None:
        self.on_arrival: Any = None


def test_attach_stamps_in_the_links_own_frame_subscriber_and_close_unhooks() -> None:
    """The arrival is the executive's own first sight of the frame, not a second subscriber's (which
    could run after the executive had already woken on it); close() leaves the link as it was."""
    frames = FakeFrameSubscriber()
    link = SimpleNamespace(frames=frames, session=None, keys=None)
    context = SimpleNamespace(robot=SimpleNamespace(sent_perf_s=None), perception=SimpleNamespace(frame=None),
                              puncture_detector=None)
    probe = LatencyProbe()
    on_tick = probe.attach(link, context, "trial")
    assert frames.on_arrival is not None
    arrived = time.perf_counter()
    frames.on_arrival(arrived, _sample(4).payload)
    context.perception.frame = _frame(4)
    context.robot.sent_perf_s = arrived + 0.002
    on_tick(1, STATE, None, {})
    assert probe.plain_ms == [pytest.approx(2.0)]
    probe.close()
    assert frames.on_arrival is None


def test_a_second_trial_does_not_match_its_frames_to_the_first_trials_stamps() -> None:
    """Seqs restart with each trial's device: an arrival the first trial never used (seq 5) must not
    become the arrival of the second trial's frame 5 (seen: a 3.2 s 'latency' in a 3-eye bench)."""
    probe = LatencyProbe()
    context = SimpleNamespace(robot=SimpleNamespace(sent_perf_s=None), perception=SimpleNamespace(frame=None),
                              puncture_detector=None)
    first = SimpleNamespace(frames=FakeFrameSubscriber(), session=None, keys=None)
    probe.attach(first, context, "trial-1")
    first.frames.on_arrival(time.perf_counter() - 3.0, _sample(5).payload)  # never ticked on
    context.perception.frame = _frame(4)
    context.robot.sent_perf_s = time.perf_counter()
    probe.on_tick(1, STATE, None, {})  # files seq 5's arrival, matches nothing
    probe.close()
    second = SimpleNamespace(frames=FakeFrameSubscriber(), session=None, keys=None)
    on_tick = probe.attach(second, context, "trial-2")
    arrived = time.perf_counter()
    second.frames.on_arrival(arrived, _sample(5).payload)
    context.perception.frame = _frame(5)
    context.robot.sent_perf_s = arrived + 0.002
    on_tick(1, STATE, None, {})
    assert probe.plain_ms == [pytest.approx(2.0)]
