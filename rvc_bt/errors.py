"""The one place for rvc-bt's exceptions.

Every error raised across a boundary of ours is one of these, so callers (the CLI above all) can map
them to exit codes and print a message that names the subject, what failed, and the remedy.
"""

from __future__ import annotations


def short_repr(value: object, limit: int = 60) -> str:
    """`repr(value)` cut to `limit` characters (ending in "..."): a bad value quoted in an error message."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class RvcError(Exception):
    """Base of every error rvc-bt raises on purpose."""


class UsageError(RvcError, ValueError):
    """Bad input from the user: a flag, a file, a parameter (CLI exit code 2)."""


class RobotModelError(RvcError, ValueError):
    """A robot description (URDF, frames, trocar point) that cannot drive the controller."""


class ControlError(RvcError, RuntimeError):
    """A controller request that cannot be formulated (wrong shapes, unknown mode)."""


class WireError(RvcError, ValueError):
    """A payload that does not decode under the wire contract (docs/wire.md)."""


class DeviceError(RvcError, ConnectionError):
    """A device that is missing, silent or refuses a request."""


class NotAvailableError(RvcError, RuntimeError):
    """A capability this build does not have yet; the message says which and why."""


class TreeError(UsageError):
    """A tree file that does not load: syntax, structure, unknown node, bad parameter, include cycle.

    The message starts with FILE:LINE:COL and names the node path (e.g. root.children[2].params.speed_mm_s).
    """


class CalibrationError(UsageError):
    """A calibration file that is missing, corrupt, stale, or made for another camera."""


class WeightsError(UsageError):
    """A model weights file that is missing or corrupt."""
