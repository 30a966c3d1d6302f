"""The reactive guard: safety conditions checked before every tick of a child, halting it in that tick.

`Guard(name, conditions, child)` is a composite whose children are the conditions followed by the
guarded child (so displays, snapshots and `tree.setup` see the conditions). Each tick it ticks every
condition first; the first one that does not return SUCCESS makes the guard FAILURE in the same tick,
after stopping the running child with INVALID (its `terminate(INVALID)` runs: a skill commands zero
velocity). When all hold, the guard ticks the child and reflects its status.

`ConditionEternalGuard` is the same check expressed as py_trees' own `EternalGuard` decorator (the
conditions are ticked inside its condition callable and do not appear as children).
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

import py_trees
from py_trees.behaviour import Behaviour
from py_trees.common import Status


class Guard(py_trees.composites.Composite):
    """Tick `conditions` first on every tick; if one fails, halt `child` now and return FAILURE."""

    def __init__(self, name: str, conditions: Sequence[Behaviour], child: Behaviour) -> None:
        if not conditions:
            raise ValueError(f"guard {name!r}: needs at least one condition")
        super().__init__(name=name, children=[*conditions, child])
        self.conditions: list[Behaviour] = list(conditions)
        self.child = child
        #: The condition that made the last tick fail (None while all hold).
        self.failed_condition: Behaviour | None = None

    def tick(self) -> Iterator[Behaviour]:
        """Check every condition, then (only if all hold) tick the guarded child."""
        if self.status != Status.RUNNING:
            for node in self.children:
                if node.status != Status.INVALID:
                    node.stop(Status.INVALID)
            self.current_child = None
            self.failed_condition = None
            self.initialise()
        for condition in self.conditions:
            yield from condition.tick()
            if condition.status != Status.SUCCESS:
                self.failed_condition = condition
                self.current_child = condition
                detail = f": {condition.feedback_message}" if condition.feedback_message else ""
                self.feedback_message = f"condition {condition.name!r} is {condition.status.value}{detail}"
                self.stop(Status.FAILURE)
                yield self
                return
        self.failed_condition = None
        self.current_child = self.child
        yield from self.child.tick()
        if self.child.status == Status.RUNNING:
            self.status = Status.RUNNING
            self.feedback_message = ""
        else:
            self.stop(self.child.status)
        yield self

    def stop(self, new_status: Status = Status.INVALID) -> None:
        """Stop with `new_status`; any still-running child (the guarded one above all) is halted with INVALID."""
        if new_status != Status.INVALID:
            for node in self.children:
                if node.status == Status.RUNNING:
                    node.stop(Status.INVALID)
        super().stop(new_status)


class ConditionEternalGuard(py_trees.decorators.EternalGuard):
    """py_trees' EternalGuard whose condition is "every one of these condition behaviours succeeds"."""

    def __init__(self, name: str, conditions: Sequence[Behaviour], child: Behaviour) -> None:
        if not conditions:
            raise ValueError(f"eternal_guard {name!r}: needs at least one condition")
        self.conditions: list[Behaviour] = list(conditions)
        self.failed_condition: Behaviour | None = None
        super().__init__(name=name, child=child, condition=self._all_hold)

    def _all_hold(self) -> bool:
        for condition in self.conditions:
            condition.tick_once()
            if condition.status != Status.SUCCESS:
                self.failed_condition = condition
                detail = f": {condition.feedback_message}" if condition.feedback_message else ""
                self.feedback_message = f"condition {condition.name!r} is {condition.status.value}{detail}"
                return False
        self.failed_condition = None
        return True

    def setup(self, **kwargs: Any) -> None:
        """Set up the hidden condition behaviours with the same arguments as the tree's setup."""
        for condition in self.conditions:
            condition.setup(**kwargs)
