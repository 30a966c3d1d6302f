"""The simulator's clocks (sim/clock.py): real-time stamps track `time.time()` from the start of serving,
through a stall that re-anchors the tick schedule; lockstep time is untouched by the wall clock."""

from __future__ import annotations

import time

from sim.clock import CONTROL_PERIOD_S, LockstepClock, RealtimeClock
from sim.server import SimConfig, SimServer

STAMP_TOLERANCE_S = 0.005


def stamp_error_s(clock: LockstepClock) -> float:
    """How far the clock's stamp is from `time.time()` right now (s)."""
    return abs(clock.now_s() - time.time())


def test_realtime_stamps_track_wall_time_after_a_stall_re_anchors_the_ticks() -> None:
    clock = RealtimeClock()
    clock.wait_next()
    clock.advance()
    time.sleep(0.3)  # far more than 5 periods behind: the tick schedule re-anchors
    assert clock.wait_next() == 0.0 and clock.overruns == 1
    assert stamp_error_s(clock) < STAMP_TOLERANCE_S
    clock.advance()
    slept_s = clock.wait_next()  # the next tick is one period on, not a race to catch up
    assert 0.0 < slept_s <= CONTROL_PERIOD_S + 1e-3
    assert stamp_error_s(clock) < STAMP_TOLERANCE_S


def test_realtime_clock_starts_when_serving_starts() -> None:
    """The simulator builds its clock before the renderer's warm-up (seconds): that wait must neither
    count as an overrun nor shift the stamps off `time.time()`."""
    clock = RealtimeClock()
    time.sleep(0.2)  # the warm-up
    clock.start()
    clock.wait_next()
    assert clock.overruns == 0 and stamp_error_s(clock) < STAMP_TOLERANCE_S


def test_lockstep_clock_start_changes_nothing() -> None:
    clock = LockstepClock()
    clock.start()
    assert clock.now_s() == 0.0 and clock.step == 0


class _Null:
    def put(self, _message: object) -> None:
        pass


class _OfflineRealtime(SimServer):
    """A real-time server without Zenoh: publishers that drop everything."""

    def _open(self) -> None:
        self._pub_frame = self._pub_truth = self._pub_state = _Null()  # type: ignore[assignment]
        self._subscribers = {}


def test_realtime_server_stamps_track_wall_time_from_the_first_step() -> None:
    server = _OfflineRealtime(SimConfig(seed=0, realtime=True, render=False))
    time.sleep(0.3)  # as the renderer's warm-up would, between the clock's creation and serving
    server._open()
    server._start_serving()
    clock = server.clock
    assert isinstance(clock, RealtimeClock)
    for _ in range(3):
        clock.wait_next()
        clock.advance()
    assert clock.overruns == 0
    assert server._last_state is not None and abs(server._last_state.stamp_s - time.time()) < 0.1
    assert stamp_error_s(clock) < STAMP_TOLERANCE_S
