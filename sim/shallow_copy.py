"""A shallow copy of a plain object, for the lockstep pipeline's per-step rig clone (`SimRig.clone`)."""

from __future__ import annotations

from typing import TypeVar

T = TypeVar("T")


def shallow_copy(obj: T) -> T:
    """What `copy.copy` gives for an instance with a plain `__dict__` (no `__slots__`, `__copy__` or
    custom pickling): a new instance sharing every attribute value, at a third to a half of its cost."""
    twin = object.__new__(type(obj))
    twin.__dict__.update(obj.__dict__)
    return twin
