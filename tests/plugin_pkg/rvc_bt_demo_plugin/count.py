"""CountTicks: a skill that succeeds after `ticks` ticks, counting them in `context.shared["ticks"][name]`.

`shared` is the executive's board for what nodes tell each other; snapshots show it as the tree's entries,
so `rvc-bt watch` and the console show the count as it goes. It never moves: a tick without a command
sends the robot a zero.
"""

from __future__ import annotations

from py_trees.common import Status
from pydantic import Field

from rvc_bt.plugins.base import PluginParams, Skill


class CountTicksParams(PluginParams):
    ticks: int = Field(3, ge=1, le=100, description="ticks until SUCCESS")


class CountTicks(Skill):
    """Succeeds after `ticks` ticks."""

    Params = CountTicksParams
    requires = ("robot", "shared")

    def start(self) -> None:
        self.context.shared.setdefault("ticks", {})[self.name] = 0

    def step(self) -> Status:
        assert isinstance(self.params, CountTicksParams)
        counts = self.context.shared["ticks"]
        counts[self.name] += 1
        return Status.SUCCESS if counts[self.name] >= self.params.ticks else Status.RUNNING
