"""Copy structlog lines into a recording while it runs, from every logger in the process.

`LogCapture` registers itself as a log tap (`rvc_bt.log.add_log_tap`): the permanent processor that
`configure_logging` installs hands it each line, whenever and on whichever thread the logger was made.
Installed and removed by `TrialRecorder`; the process's own log output is unchanged.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping
from typing import Any

from rvc_bt.log import add_log_tap, get_logger, remove_log_tap

# foxglove.LogLevel numbers
LEVELS = {"debug": 1, "info": 2, "warning": 3, "warn": 3, "error": 4, "exception": 4, "critical": 5,
          "fatal": 5}
_NOT_FIELDS = ("event", "timestamp", "level", "component")

_log = get_logger("recording.logs")


def format_line(method_name: str, event_dict: Mapping[str, Any]) -> tuple[int, str, str]:
    """A structlog line as (foxglove level, "event key=value ...", component name)."""
    text = str(event_dict.get("event", ""))
    fields = {k: v for k, v in event_dict.items() if k not in _NOT_FIELDS}
    if fields:
        text += " " + " ".join(f"{k}={v}" for k, v in fields.items())
    return LEVELS.get(method_name, 0), text, str(event_dict.get("component", ""))


class LogCapture:
    """Hand every log line to `sink(level, message, name)` from construction until `detach()`.

    Lines from any thread are handed over on that thread; `sink` must be thread-safe and must not block
    (`TrialRecorder.log` only queues). Once `detach()` has returned, `sink` is not called again. A sink
    that raises never reaches the caller's logging call: the line is counted in `failed`, the latest
    error kept in `last_error`, and a warning logged (the first three, then every hundredth).
    """

    def __init__(self, sink: Callable[[int, str, str], None]) -> None:
        self.sink = sink
        self.captured = 0
        self.failed = 0
        self.last_error = ""
        self._lock = threading.RLock()  # held while the sink runs, so detach() waits for a line in flight
        self._active = True
        add_log_tap(self._on_line)

    def _on_line(self, method_name: str, event_dict: Mapping[str, Any]) -> None:
        with self._lock:
            if not self._active:
                return
            try:
                self.sink(*format_line(method_name, event_dict))
                self.captured += 1
                return
            except Exception as exc:  # a log line must never fail because of the recording
                self.failed += 1
                self.last_error = repr(exc)
                failed = self.failed
        if failed <= 3 or failed % 100 == 0:  # printed, not re-captured (the tap is not re-entered)
            _log.warning("log_capture_failed", error=self.last_error, failed=failed)

    @property
    def active(self) -> bool:
        """Whether lines are still being captured."""
        return self._active

    def detach(self) -> None:
        """Stop capturing (safe to call twice); blocks until a line being handed over has been."""
        remove_log_tap(self._on_line)
        with self._lock:
            self._active = False
