"""Checks of command-line values that several commands share: numbers in range, output paths we can write.

Every check raises `UsageError` (CLI exit 2) with a message naming the flag and the value, and is meant to
run before anything starts or moves, so a typo never costs a trial or a bench that has already been
measured. The path checks leave nothing behind: they probe with a temporary file and create no folders
(the commands create them, as before, when they write).

The leading underscore keeps `rvc_bt.cli` from loading this module as a subcommand (it loads every
module here whose name does not start with one).
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

from rvc_bt.errors import UsageError


def positive_finite(flag: str, value: float) -> float:
    """`value` if it is a finite number above 0 (NaN compares false with everything: a NaN budget is none)."""
    if not math.isfinite(value) or value <= 0:
        raise UsageError(f"{flag} {value}: expected a finite number above 0")
    return value


def int_at_least(flag: str, value: int, minimum: int) -> int:
    """`value` if it is at least `minimum`."""
    if value < minimum:
        raise UsageError(f"{flag} {value}: expected an integer >= {minimum}")
    return value


def _nearest_existing(path: Path) -> Path:
    """`path` or the closest of its ancestors that exists (what `mkdir(parents=True)` would build under)."""
    current = path
    while not current.exists() and current != current.parent:
        current = current.parent
    return current


def _probe_writable(flag: str, path: Path, folder: Path) -> None:
    """Create and remove a temporary file in `folder`: the only test that holds for root and read-only mounts."""
    try:
        tempfile.TemporaryFile(dir=folder).close()  # created, then gone (never linked, or unlinked at close)
    except OSError as exc:
        raise UsageError(f"{flag} {path}: cannot create files in {folder} ({exc.strerror or exc})") from None


def _check_folder_can_hold(flag: str, path: Path, folder: Path) -> None:
    """`folder` (to hold `path`) exists and is writable, or can be created under a writable ancestor."""
    existing = _nearest_existing(folder)
    if not existing.is_dir():
        raise UsageError(f"{flag} {path}: {existing} is not a folder")
    _probe_writable(flag, path, existing)


def writable_file(flag: str, path: Path) -> Path:
    """`path` if a file can be written there: not a folder, an existing file writable, its folder creatable.

    Args:
        flag: the option the path came from, for the message (e.g. `--json`).
        path: the output file.
    Raises:
        UsageError: naming `flag` and `path`, with the reason.
    """
    target = path.resolve()  # a symlink is checked where it points (a dangling one: where it would create)
    if target.is_dir():
        raise UsageError(f"{flag} {path}: is a folder, expected a file path")
    if target.exists():
        if target.is_char_device() or target.is_fifo():  # /dev/null, /dev/stdout on a pipe: written as before
            return path
        if not target.is_file():
            raise UsageError(f"{flag} {path}: exists and is not a regular file")
        if not os.access(target, os.W_OK):
            raise UsageError(f"{flag} {path}: the file exists and is not writable")
    _check_folder_can_hold(flag, path, target.parent)
    return path


def writable_folder(flag: str, path: Path) -> Path:
    """`path` if files can be written in it: an existing writable folder, or one that can be created."""
    if path.exists() and not path.is_dir():
        raise UsageError(f"{flag} {path}: exists and is not a folder")
    _check_folder_can_hold(flag, path, path)
    return path
