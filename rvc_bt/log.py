"""Configure structlog once: human-readable lines on a TTY, JSON lines otherwise.

Every line carries the trial id (bound with `bind_trial`) and, where a behaviour logs, its node name.
"""

from __future__ import annotations

import logging
import sys
import uuid
from typing import Literal

import structlog

LogFormat = Literal["auto", "console", "json"]

_configured = False


def configure_logging(log_format: LogFormat = "auto", level: str = "info") -> None:
    """Install the processors and renderer; safe to call again (the last call wins)."""
    global _configured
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
            renderer,
        ],
        wrapper_class=structlog.make_filtering_bound_logger(logging.getLevelNamesMapping()[level.upper()]),
        logger_factory=structlog.PrintLoggerFactory(file=sys.stderr),
        cache_logger_on_first_use=False,
    )
    _configured = True


def bind_trial(trial_id: str | None = None) -> str:
    """Bind a trial id to every following log line of this context; returns the id."""
    trial = trial_id or uuid.uuid4().hex[:12]
    structlog.contextvars.bind_contextvars(trial_id=trial)
    return trial


def get_logger(name: str) -> structlog.typing.FilteringBoundLogger:
    """Return a logger bound to a component name (configuring defaults on first use)."""
    if not _configured:
        configure_logging()
    return structlog.get_logger(name).bind(component=name)
