"""Base classes for tree plug-ins: a skill (drives motion) or a condition (reads detectors), with typed params.

A plug-in is a py_trees `Behaviour` with a pydantic parameter model (`Params`, units in the field names,
ranges in `Field(ge=..., le=...)`, a description per field that `rvc-bt plugins` prints). `__init__` holds
settings only, so a tree loads, validates and draws with no device present; `setup(context=...)` receives
the executive's devices and detectors once and fails loudly when one is missing.
"""

from __future__ import annotations

from abc import abstractmethod
from typing import Any, ClassVar

import py_trees
from pydantic import BaseModel, ConfigDict

from rvc_bt.errors import DeviceError
from rvc_bt.log import get_logger

_log = get_logger("plugin")


class PluginParams(BaseModel):
    """Parameters of a plug-in; unknown keys are errors, values are validated at load time."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class NoParams(PluginParams):
    """For plug-ins that take no parameters."""


class Plugin(py_trees.behaviour.Behaviour):
    """Common part of skills and conditions: name, params, and the injected executive context."""

    Params: ClassVar[type[PluginParams]] = NoParams
    #: What the node needs from the context (attribute names of rvc_bt.executive.context.Context).
    requires: ClassVar[tuple[str, ...]] = ()
    kind: ClassVar[str] = "plugin"

    def __init__(self, name: str, params: PluginParams | None = None) -> None:
        super().__init__(name=name)
        self.params = params if params is not None else self.Params()
        self.context: Any = None

    def setup(self, **kwargs: Any) -> None:
        """Receive `context=` from the tree's setup; check that everything this node needs is there."""
        context = kwargs.get("context")
        if context is None:
            raise DeviceError(f"{self.kind} {self.name!r} ({type(self).__name__}): tree.setup() got no context=")
        missing = [need for need in self.requires if getattr(context, need, None) is None]
        if missing:
            raise DeviceError(f"{self.kind} {self.name!r} ({type(self).__name__}) needs {', '.join(missing)}, "
                              "which this executive does not provide")
        self.context = context


class Skill(Plugin):
    """A motion: `initialise` starts it, `update` advances one MPC step (never blocks), `terminate` stops it.

    Subclasses implement `start()` and `step()`; this base guarantees a zero-velocity command whenever the
    skill ends for any reason other than a clean finish of its own (halted, failed), in that same tick.
    """

    kind: ClassVar[str] = "skill"
    requires: ClassVar[tuple[str, ...]] = ("robot",)
    # True while the skill waits for a person (a goal click): those ticks are not part of the procedure's
    # time budget (`--max-duration`), which a lockstep clock would otherwise spend ~10x faster than the
    # person's wall-clock seconds.
    waiting_for_operator: bool = False

    def initialise(self) -> None:
        self._fault: str | None = None
        try:
            self.start()
        except Exception as exc:  # a fault in a plug-in must not crash a running trial
            self._fault = f"{type(exc).__name__}: {exc}"
            _log.exception("skill_fault", node=self.name, phase="start")

    def update(self) -> py_trees.common.Status:
        if getattr(self, "_fault", None) is None:
            try:
                return self.step()
            except Exception as exc:  # stop, report, and let the tree's guards and fallbacks decide
                self._fault = f"{type(exc).__name__}: {exc}"
                _log.exception("skill_fault", node=self.name, phase="step")
        if self.context is not None:
            self.context.robot.stop(reason=f"{self.name}: fault")
        self.feedback_message = f"fault: {self._fault}"
        return py_trees.common.Status.FAILURE

    def terminate(self, new_status: py_trees.common.Status) -> None:
        if self.context is not None and new_status != py_trees.common.Status.SUCCESS:
            why = "halted" if new_status == py_trees.common.Status.INVALID else new_status.value.lower()
            self.context.robot.stop(reason=f"{self.name}: {why}")
        self.on_end(new_status)

    @abstractmethod
    def start(self) -> None:
        """Read parameters and the context; begin the motion."""

    @abstractmethod
    def step(self) -> py_trees.common.Status:
        """Advance one control tick: compute and send one command; RUNNING, SUCCESS or FAILURE."""

    def on_end(self, new_status: py_trees.common.Status) -> None:
        """Hook for clean-up after the stop (optional)."""
        del new_status


class Condition(Plugin):
    """A check that reads detectors or device state; SUCCESS when it holds, FAILURE otherwise."""

    kind: ClassVar[str] = "condition"

    def update(self) -> py_trees.common.Status:
        try:
            holds, message = self.check()
        except Exception as exc:  # a failing check fails safe: the condition does not hold
            _log.exception("condition_fault", node=self.name)
            holds, message = False, f"fault: {type(exc).__name__}: {exc}"
        self.feedback_message = message
        return py_trees.common.Status.SUCCESS if holds else py_trees.common.Status.FAILURE

    @abstractmethod
    def check(self) -> tuple[bool, str]:
        """Return (holds, a short feedback message)."""
