"""Copy structlog lines into a recording while it runs: a processor inserted before the renderer.

Installed and removed by `TrialRecorder`; the process's own log output is unchanged.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import structlog

# foxglove.LogLevel numbers
LEVELS = {"debug": 1, "info": 2, "warning": 3, "warn": 3, "error": 4, "exception": 4, "critical": 5}


class LogCapture:
    """A structlog processor that hands every line to `sink(level, message, name)` and passes it on."""

    def __init__(self, sink: Callable[[int, str, str], None]) -> None:
        self.sink = sink
        processors = list(structlog.get_config().get("processors", []))
        # before the renderer (the last processor), so it sees the event dict, not the rendered text
        processors.insert(max(0, len(processors) - 1), self)
        structlog.configure(processors=processors)

    def __call__(self, _logger: Any, method_name: str, event_dict: dict[str, Any]) -> dict[str, Any]:
        try:
            fields = {k: v for k, v in event_dict.items() if k not in ("event", "timestamp", "level", "component")}
            text = str(event_dict.get("event", ""))
            if fields:
                text += " " + " ".join(f"{k}={v}" for k, v in fields.items())
            self.sink(LEVELS.get(method_name, 0), text, str(event_dict.get("component", "")))
        except Exception:  # a log line must never fail because of the recording
            return event_dict
        return event_dict

    def detach(self) -> None:
        """Remove this processor again (safe to call twice)."""
        processors = [p for p in structlog.get_config().get("processors", []) if p is not self]
        structlog.configure(processors=processors)
