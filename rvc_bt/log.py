"""Configure structlog once: human-readable lines on a TTY, JSON lines otherwise.

Every line carries the trial id (bound with `bind_trial`) and, where a behaviour logs, its node name.

Log taps: every processor chain `configure_logging` builds holds one permanent processor that hands each
event dict to the taps registered now (`add_log_tap`; a recording's `LogCapture` is one). Loggers are made
once at import time and keep the chain they were made with, so a tap registered later still sees their
lines; swapping structlog's processors instead would reach only loggers made after the swap.
"""

from __future__ import annotations

import contextlib
import logging
import sys
import threading
import time
import uuid
from collections.abc import Callable, Mapping
from typing import Any, Literal, cast

import structlog

LogFormat = Literal["auto", "console", "json"]
LogTap = Callable[[str, Mapping[str, Any]], None]
"""`tap(method_name, event_dict)`: called on the logging thread, before the renderer; must not block."""

_configured = False
_taps: tuple[LogTap, ...] = ()  # replaced, never mutated: the processor reads it without the lock
_taps_lock = threading.Lock()
_in_tap = threading.local()


def forward_to_taps(_logger: Any, method_name: str, event_dict: structlog.typing.EventDict
                    ) -> structlog.typing.EventDict:
    """The permanent processor: give every registered tap a copy of the line; never raises, never blocks.

    A line logged by a tap itself (on the same thread) is printed but not handed to the taps again.
    """
    taps = _taps
    if not taps or getattr(_in_tap, "active", False):
        return event_dict
    _in_tap.active = True
    try:
        for tap in taps:
            # a log line must never fail because of a tap (a tap counts its own faults)
            with contextlib.suppress(Exception):
                tap(method_name, dict(event_dict))
    finally:
        _in_tap.active = False
    return event_dict


def add_log_tap(tap: LogTap) -> None:
    """Hand every following log line of every logger (made before or after this call) to `tap`."""
    global _taps
    ensure_log_taps()
    with _taps_lock:
        if tap not in _taps:
            _taps = (*_taps, tap)


def remove_log_tap(tap: LogTap) -> None:
    """Stop handing lines to `tap` (safe to call twice); a line being handed over right now may still arrive."""
    global _taps
    with _taps_lock:
        _taps = tuple(t for t in _taps if t != tap)


def ensure_log_taps() -> None:
    """Configure the defaults if nothing did yet; put the tap processor back if someone reconfigured structlog.

    The second case covers a caller that replaced the processors with `structlog.configure` after
    `configure_logging`: every logger (a lazy proxy: see get_logger) reaches the taps again.
    """
    if not _configured:
        configure_logging()
        return
    processors = list(structlog.get_config().get("processors", []))
    if forward_to_taps not in processors:
        processors.insert(max(0, len(processors) - 1), forward_to_taps)
        structlog.configure(processors=processors)


RECORD_MIN_LEVEL = logging.INFO  # a recording keeps lines from here up whatever the terminal shows


def _print_filter(print_level: int) -> structlog.typing.Processor:
    """The processor after the taps that drops lines below the terminal's level: the level filter of
    the loggers themselves lets through what a recording keeps (RECORD_MIN_LEVEL and up)."""
    names = logging.getLevelNamesMapping()

    def drop_below(_logger: Any, _method_name: str, event_dict: structlog.typing.EventDict
                   ) -> structlog.typing.EventDict:
        if names.get(str(event_dict.get("level", "info")).upper(), logging.INFO) < print_level:
            raise structlog.DropEvent
        return event_dict

    return drop_below


class _StderrNow:
    """Writes to whatever `sys.stderr` is at the moment of the write: loggers are lazy and long-lived, and
    a stream captured when logging was configured (a test's, a redirected one) may be closed since."""

    def write(self, text: str) -> int:
        return sys.stderr.write(text)

    def flush(self) -> None:
        sys.stderr.flush()


_STDERR_NOW = _StderrNow()


def configure_logging(log_format: LogFormat = "auto", level: str = "info") -> None:
    """Install the processors and renderer; safe to call again (the last call wins).

    `level` is what the terminal shows; the log taps (a recording's LogCapture) see info lines and up
    even below it, so `--log-level warning` quiets the terminal, not the trial's recording."""
    global _configured
    print_level = logging.getLevelNamesMapping()[level.upper()]
    use_console = sys.stderr.isatty() if log_format == "auto" else log_format == "console"
    renderer: structlog.typing.Processor = (
        structlog.dev.ConsoleRenderer(colors=sys.stderr.isatty())
        if use_console
        else structlog.processors.JSONRenderer()
    )
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            structlog.processors.StackInfoRenderer(),
            structlog.processors.format_exc_info,
            forward_to_taps,  # before the renderer: taps see the event dict, not the rendered text
            _print_filter(print_level),
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(min(print_level, RECORD_MIN_LEVEL)),
        logger_factory=structlog.PrintLoggerFactory(file=_STDERR_NOW),  # type: ignore[arg-type]
        cache_logger_on_first_use=False,
    )
    _configured = True


def bind_trial(trial_id: str | None = None) -> str:
    """Bind a trial id to every following log line of this context; returns the id."""
    trial = trial_id or uuid.uuid4().hex[:12]
    structlog.contextvars.bind_contextvars(trial_id=trial)
    return trial


def get_logger(name: str) -> structlog.typing.FilteringBoundLogger:
    """Return a logger of a component name (configuring defaults on first use).

    A lazy proxy, not a bound logger: modules make their logger at import, before the CLI parses
    --log-format/--log-level, and a proxy takes the configuration in force at each call (a logger bound at
    import kept the defaults: JSON at info level, whatever the flags said)."""
    if not _configured:
        configure_logging()
    return cast(structlog.typing.FilteringBoundLogger, structlog.get_logger(name, component=name))


class RateLimitedLog:
    """Warn through `logger` at once the first time, then at most one line per `period_s`, with the number
    of warnings suppressed since the last line: for faults that can repeat every frame or message."""

    def __init__(self, logger: Any, period_s: float = 1.0) -> None:
        self._logger = logger
        self._period_s = period_s
        self._last_s = -float("inf")
        self._suppressed = 0
        self._lock = threading.Lock()

    def warning(self, event: str, **fields: Any) -> None:
        now = time.monotonic()
        with self._lock:
            if now - self._last_s < self._period_s:
                self._suppressed += 1
                return
            suppressed, self._suppressed, self._last_s = self._suppressed, 0, now
        self._logger.warning(event, suppressed_since_last=suppressed, **fields)
