"""Small plug-ins and a context shared by the tree tests (no tests here): real py_trees behaviours.

`Move` runs for `ticks` ticks and records how it ended; `Flag` holds while `context.flags[key]` is true;
`Stay` never finishes. A `FakeContext` stands for the executive's devices (`robot.stop` is recorded).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar

from py_trees.common import Status
from pydantic import Field

from rvc_bt.plugins.base import Condition, NoParams, PluginParams, Skill
from rvc_bt.tree import Registry


class FakeRobot:
    """Records every stop command (the zero-velocity command a halted skill must send)."""

    def __init__(self) -> None:
        self.stops: list[str] = []

    def stop(self, reason: str) -> None:
        self.stops.append(reason)


@dataclass
class FakeContext:
    robot: FakeRobot = field(default_factory=FakeRobot)
    flags: dict[str, bool] = field(default_factory=dict)


class MoveParams(PluginParams):
    speed_mm_s: float = Field(0.1, gt=0.0, le=2.0, description="tip speed")
    distance_mm: float = Field(1.0, ge=0.0, le=5.0, description="how far")
    ticks: int = Field(3, ge=1, le=1000, description="ticks until done")
    succeed: bool = Field(True, description="finish with SUCCESS (else FAILURE)")


class Move(Skill):
    """Runs `ticks` ticks, then SUCCESS or FAILURE; remembers every terminate status."""

    Params: ClassVar[type[PluginParams]] = MoveParams

    def __init__(self, name: str, params: PluginParams | None = None) -> None:
        super().__init__(name, params)
        self.count = 0
        self.starts = 0
        self.ended: list[Status] = []

    def start(self) -> None:
        self.count = 0
        self.starts += 1

    def step(self) -> Status:
        assert isinstance(self.params, MoveParams)
        self.count += 1
        if self.count < self.params.ticks:
            return Status.RUNNING
        return Status.SUCCESS if self.params.succeed else Status.FAILURE

    def on_end(self, new_status: Status) -> None:
        self.ended.append(new_status)


class Stay(Move):
    """Never finishes by itself."""

    Params: ClassVar[type[PluginParams]] = NoParams

    def step(self) -> Status:
        self.count += 1
        return Status.RUNNING


class FlagParams(PluginParams):
    key: str = Field(description="flag to read from the context")


class Flag(Condition):
    """Holds while `context.flags[key]` is true."""

    Params = FlagParams
    requires = ("flags",)

    def check(self) -> tuple[bool, str]:
        assert isinstance(self.params, FlagParams)
        holds = bool(self.context.flags.get(self.params.key, False))
        return holds, f"{self.params.key}={'up' if holds else 'down'}"


class RobotOK(Condition):
    def check(self) -> tuple[bool, str]:
        return bool(self.context.flags.get("robot_ok", True)), "robot"


def registry() -> Registry:
    """A registry with the fakes under the names the fixture trees use."""
    reg = Registry()
    reg.register("skill", "Move", Move)
    reg.register("skill", "Stay", Stay)
    reg.register("skill", "WaitForGoal", Move)
    reg.register("condition", "Flag", Flag)
    reg.register("condition", "RobotOK", RobotOK)
    return reg


def ctx(**flags: Any) -> FakeContext:
    return FakeContext(flags={k: bool(v) for k, v in flags.items()})
