"""A timeout decorator on the executive's clock: simulated seconds in lockstep, wall seconds in real time.

py_trees' Timeout reads the wall clock, which in lockstep (faster or slower than real time) would make a
tree's timing depend on the machine. This one takes its clock from the context given at setup (the robot
state's stamps); with no context it falls back to the wall clock.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import py_trees
from py_trees.common import Status


class ClockTimeout(py_trees.decorators.Decorator):
    """FAILURE (and halt the child) when the child runs longer than `duration_s` on the executive's clock."""

    def __init__(self, name: str, child: py_trees.behaviour.Behaviour, duration_s: float) -> None:
        super().__init__(name=name, child=child)
        self.duration_s = duration_s
        self._clock: Callable[[], float] = time.monotonic
        self._started_s = 0.0

    @property
    def duration(self) -> float:
        """The limit in seconds (the attribute name py_trees' Timeout uses)."""
        return self.duration_s

    def setup(self, **kwargs: Any) -> None:
        context = kwargs.get("context")
        if context is not None and hasattr(context, "now_s"):
            self._clock = lambda: float(context.now_s)

    def initialise(self) -> None:
        self._started_s = self._clock()
        self.feedback_message = ""

    def update(self) -> Status:
        elapsed = self._clock() - self._started_s
        if elapsed > self.duration_s:
            self.feedback_message = f"timed out after {elapsed:.1f} s (limit {self.duration_s:g} s)"
            return Status.FAILURE
        return self.decorated.status
