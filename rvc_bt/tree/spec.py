"""The node vocabulary of a tree file: which kind keys exist, what fields each takes, and the validated spec.

A node is a YAML mapping with exactly one kind key (`sequence`, `timeout`, `skill`, ...). Its value is the
node name (for skills and conditions: the registered plug-in name). `KINDS` says per kind which structural
keys it has (children / child / while) and which pydantic model validates its other fields. `NodeSpec` is
what validation hands to the builder and to `rvc-bt show`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from rvc_bt.plugins.base import PluginParams
from rvc_bt.tree.source import Loc


class _Fields(BaseModel):
    """Fields of a composite or decorator (besides its name and children); unknown keys are errors."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class NoFields(_Fields):
    """A node kind without fields of its own (inverter, status mappers)."""


class CompositeFields(_Fields):
    memory: bool = Field(description="resume at the running child (true) or re-check from the first (false)")


class ParallelFields(_Fields):
    policy: Literal["success_on_all", "success_on_one", "success_on_selected"] = Field(
        description="when the parallel succeeds; any child failing fails it")
    selected: list[str] | None = Field(default=None, description="names of the children for success_on_selected")
    synchronise: bool = Field(default=False, description="skip children that already succeeded until done")


class TimeoutFields(_Fields):
    duration_s: float = Field(gt=0.0, le=3600.0, description="FAILURE if the child still runs after this long")


class RetryFields(_Fields):
    num_failures: int = Field(ge=1, le=1000, description="failures allowed before the decorator fails")


class RepeatFields(_Fields):
    num_success: int = Field(le=100000, description="successes needed (-1: forever)")

    @field_validator("num_success")
    @classmethod
    def _count_or_forever(cls, value: int) -> int:
        """Refuse 0 and negatives other than -1: py_trees' Repeat would succeed at once or never count."""
        if value != -1 and value < 1:
            raise ValueError("is not a repeat count: expected at least 1, or -1 to repeat for ever")
        return value


class OneShotFields(_Fields):
    policy: Literal["on_completion", "on_successful_completion"] = Field(
        default="on_successful_completion", description="latch after any completion, or only after success")


@dataclass(frozen=True)
class Kind:
    """One kind key: its family and the structure and fields it takes."""

    key: str
    family: Literal["composite", "decorator", "guard", "leaf", "include"]
    fields: type[BaseModel] | None = None      # None: leaf/include (params checked elsewhere)
    structural: tuple[str, ...] = ()           # "children", "child", "while"
    description: str = ""


_MAPPERS = {
    "success_is_failure": "SUCCESS → FAILURE",
    "success_is_running": "SUCCESS → RUNNING",
    "failure_is_success": "FAILURE → SUCCESS",
    "failure_is_running": "FAILURE → RUNNING",
    "running_is_failure": "RUNNING → FAILURE",
    "running_is_success": "RUNNING → SUCCESS",
}

KINDS: dict[str, Kind] = {
    "sequence": Kind("sequence", "composite", CompositeFields, ("children",),
                     "tick children in order until one fails"),
    "selector": Kind("selector", "composite", CompositeFields, ("children",),
                     "tick children in order until one succeeds"),
    "parallel": Kind("parallel", "composite", ParallelFields, ("children",), "tick every child every tick"),
    "timeout": Kind("timeout", "decorator", TimeoutFields, ("child",), "fail the child after duration_s"),
    "retry": Kind("retry", "decorator", RetryFields, ("child",), "rerun a failing child up to num_failures times"),
    "repeat": Kind("repeat", "decorator", RepeatFields, ("child",), "rerun a succeeding child num_success times"),
    "inverter": Kind("inverter", "decorator", NoFields, ("child",), "swap SUCCESS and FAILURE"),
    "one_shot": Kind("one_shot", "decorator", OneShotFields, ("child",), "run the child to completion once"),
    **{key: Kind(key, "decorator", NoFields, ("child",), text) for key, text in _MAPPERS.items()},
    "guard": Kind("guard", "guard", NoFields, ("while", "child"),
                  "reactive: check the conditions every tick; halt the child in the tick one fails"),
    "eternal_guard": Kind("eternal_guard", "guard", NoFields, ("while", "child"),
                          "py_trees EternalGuard over the conditions (same semantics, conditions hidden)"),
    "skill": Kind("skill", "leaf", None, (), "a registered skill (motion)"),
    "condition": Kind("condition", "leaf", None, (), "a registered condition (check)"),
    "include": Kind("include", "include", None, (), "a subtree from another file, with parameters"),
}

#: Keys every node may carry besides its kind key.
COMMON_KEYS = ("name",)
LEAF_KEYS = ("name", "params")
INCLUDE_KEYS = ("name", "params")


def snake_case(name: str) -> str:
    """`WaitForGoal` → `wait_for_goal`, `RCMWithin` → `rcm_within` (default node names of plug-ins)."""
    step = re.sub(r"([A-Z]+)([A-Z][a-z])", r"\1_\2", name)
    return re.sub(r"([a-z0-9])([A-Z])", r"\1_\2", step).lower()


@dataclass
class NodeSpec:
    """A validated node: kind, unique name, type, fields or params, children, and where it was written."""

    kind: str                                  # a KINDS key (never "include": includes are spliced in)
    name: str
    loc: Loc
    path: str                                  # node path, e.g. root.children[2].child
    type_name: str = ""                        # registered plug-in name for skill/condition
    fields: BaseModel | None = None            # decorator / composite fields
    params: PluginParams | None = None         # plug-in params
    children: list[NodeSpec] = field(default_factory=list)    # children / the one child
    conditions: list[NodeSpec] = field(default_factory=list)  # guard `while`
    included_from: str = ""                    # "FILE" when this subtree came through include

    def walk(self) -> list[NodeSpec]:
        """This node and all below it, depth first (guard conditions before the guarded child)."""
        out = [self]
        for node in (*self.conditions, *self.children):
            out.extend(node.walk())
        return out

    def describe(self) -> dict[str, Any]:
        """A plain-data view (for `show --json`-like output and snapshots)."""
        data: dict[str, Any] = {"kind": self.kind, "name": self.name, "at": str(self.loc)}
        if self.type_name:
            data["type"] = self.type_name
        if self.fields is not None:
            data["fields"] = self.fields.model_dump()
        if self.params is not None:
            data["params"] = self.params.model_dump()
        if self.conditions:
            data["while"] = [c.describe() for c in self.conditions]
        if self.children:
            data["children"] = [c.describe() for c in self.children]
        return data
