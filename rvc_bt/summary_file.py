"""Summary files (`--json`, a report's summary.json): strict JSON, written whole or not at all.

A summary is written after the work (a bench, a trial, an evaluation), so a failure to write it must not
cost the result: the file is written beside its destination and renamed over it (a full disk leaves the
old file, never half a new one), and when that fails the error names the path and the reason and the
summary goes to stderr, so the measurement is still in the user's hands. NaN and infinities become null:
strict JSON that any reader (jq, JavaScript) takes.
"""

from __future__ import annotations

import json
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

from rvc_bt.errors import RvcError


class SummaryWriteError(RvcError, OSError):
    """A summary that could not be written; its text was printed to stderr instead (CLI exit code 1)."""


def strict_json(value: Any) -> Any:
    """A copy of JSON-like data (dicts, lists, tuples, numbers, strings) with NaN and ±inf as None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [strict_json(v) for v in value]
    return value


def write_summary(flag: str, path: Path, summary: Any) -> None:
    """Write `summary` to `path` as indented strict JSON, creating its folder.

    Args:
        flag: what named the path, for the message (e.g. `--json`).
        path: the file; a device or FIFO (/dev/stdout) is written directly, anything else atomically.
        summary: JSON-like data; numbers that are not finite are written as null.
    Raises:
        SummaryWriteError: naming `flag`, `path` and the reason, after printing the text to stderr.
    """
    text = json.dumps(strict_json(summary), indent=2, allow_nan=False) + "\n"
    try:
        _write_whole(path, text)
    except OSError as exc:
        sys.stderr.write(text)
        raise SummaryWriteError(f"{flag} {path}: could not write the summary ({exc.strerror or exc}); "
                                f"it is printed above on stderr") from None


def _write_whole(path: Path, text: str) -> None:
    """`path` holds `text` afterwards, or, on an error, what it held before."""
    target = path.resolve()
    if target.exists() and (target.is_char_device() or target.is_fifo()):
        with open(target, "w") as fh:
            fh.write(text)
        return
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0o600; a summary is as readable as any file
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _umask() -> int:
    """The process's umask, read from /proc (setting and restoring it would race other threads); 0o022 off
    Linux."""
    try:
        status = Path("/proc/self/status").read_text()
    except OSError:
        return 0o022
    for line in status.splitlines():
        if line.startswith("Umask:") and len(line.split()) == 2:
            return int(line.split()[1], 8)
    return 0o022
