"""A stop request from a signal (SIGINT/SIGTERM) that the tick loop cannot lose.

The signal handler raises KeyboardInterrupt wherever the main thread is, and code that swallows
exceptions (for example an object finalizer run by the per-tick garbage collection, which prints "Exception
ignored" and goes on) would lose it: 1 run in 12 of `tests/test_run_e2e.py`'s signal test ran to its time
budget. So the handler also records the request here, and the runner takes it at every tick.
"""

from __future__ import annotations

import signal
import threading

_requested = threading.Event()


def request() -> None:
    """Record a stop request (called from the signal handler)."""
    _requested.set()


def take() -> bool:
    """Whether a stop was requested since the last take; clears it (a second signal makes a second one)."""
    if _requested.is_set():
        _requested.clear()
        return True
    return False


def install() -> None:
    """SIGINT and SIGTERM record a stop request and raise KeyboardInterrupt in the main thread."""

    def handler(_signum: int, _frame: object) -> None:
        request()
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
