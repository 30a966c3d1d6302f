"""How simulated time advances: lockstep (one step per accepted command) or real time (wall clock).

Both clocks count control steps at `CONTROL_RATE_HZ` and say when a frame is due (every `FRAME_EVERY`
steps, i.e. 30 Hz). Lockstep stamps are simulated seconds from the start; real-time stamps are wall-clock
epoch seconds (`time.time()`), so remote clients can set deadlines against them. The real-time clock is
anchored when serving starts (`start()`); catching up after a long stall moves the tick schedule only,
never the stamps.
"""

from __future__ import annotations

import time

CONTROL_RATE_HZ = 60.0
CONTROL_PERIOD_S = 1.0 / CONTROL_RATE_HZ
FRAME_EVERY = 2  # control steps per rendered frame: 30 Hz
FRAME_RATE_HZ = CONTROL_RATE_HZ / FRAME_EVERY


class LockstepClock:
    """Simulated time: step k happens at k·dt, whatever the wall clock does."""

    realtime = False

    def __init__(self, period_s: float = CONTROL_PERIOD_S) -> None:
        self.period_s = period_s
        self.step = 0

    def now_s(self) -> float:
        """Stamp of the current step (simulated seconds since the start)."""
        return self.step * self.period_s

    def sim_time_s(self) -> float:
        """Simulated seconds since the start (drives eye motion and rendering)."""
        return self.step * self.period_s

    def advance(self) -> None:
        """Count one step."""
        self.step += 1

    def frame_due(self) -> bool:
        """True when the current step gets a frame."""
        return self.step % FRAME_EVERY == 0

    def start(self) -> None:
        """Serving starts now (step 0): nothing to do for simulated time."""

    def reset(self) -> None:
        """Back to step 0."""
        self.step = 0


class RealtimeClock(LockstepClock):
    """Wall-clock steps at the control rate; `wait_next` sleeps to the next tick (never drifts).

    Two anchors: the stamp anchor (`_t0_wall`, `_t0_mono`: one instant read on both clocks) makes
    `now_s` track `time.time()`; the tick anchor (`_tick0_mono`) schedules the steps and is the only one
    moved when the loop falls far behind.
    """

    realtime = True

    def __init__(self, period_s: float = CONTROL_PERIOD_S) -> None:
        super().__init__(period_s)
        self.overruns = 0
        self._anchor()

    def _anchor(self) -> None:
        """Read both clocks now: stamps from here track `time.time()`, and step 0's tick is now."""
        self._t0_mono = time.monotonic()
        self._t0_wall = time.time()
        self._tick0_mono = self._t0_mono

    def now_s(self) -> float:
        """Wall-clock epoch seconds, monotonic within the run (derived from the monotonic clock)."""
        return self._t0_wall + (time.monotonic() - self._t0_mono)

    def start(self) -> None:
        """Serving starts now: anchor the stamps and the tick schedule here (e.g. after the renderer's
        warm-up, which would otherwise count as one long overrun)."""
        self._anchor()

    def wait_next(self) -> float:
        """Sleep until the next step is due; returns the wall seconds slept (0 on an overrun, counted)."""
        due = self._tick0_mono + (self.step + 1) * self.period_s
        lag = due - time.monotonic()
        if lag <= 0.0:
            self.overruns += 1
            if -lag > 5 * self.period_s:  # far behind (e.g. suspended): re-anchor the ticks instead of racing
                self._tick0_mono = time.monotonic() - (self.step + 1) * self.period_s
            return 0.0
        time.sleep(lag)
        return lag

    def reset(self) -> None:
        super().reset()
        self._anchor()
