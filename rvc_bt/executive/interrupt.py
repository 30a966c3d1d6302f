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
_installed = False  # whether install() set our handlers (tests and library callers keep Python's own)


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

    global _installed

    def handler(_signum: int, _frame: object) -> None:
        request()
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    _installed = True


def record_only() -> None:
    """Once the tick loop has ended: SIGINT and SIGTERM only record a stop request (`take()` sees it).

    The trial's summary, its JSON and the recording's last messages are written after the loop; a signal
    raised there lost the finished trial's result ("interrupted", exit 1). Does nothing unless `install()`
    set the handlers, or off the main thread.
    """
    if not _installed or threading.current_thread() is not threading.main_thread():
        return

    def handler(_signum: int, _frame: object) -> None:
        request()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
