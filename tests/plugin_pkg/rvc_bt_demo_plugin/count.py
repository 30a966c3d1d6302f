"""CountTicks: a skill that succeeds after `ticks` ticks, counting them in `context.counts[name]`."""

from __future__ import annotations

from py_trees.common import Status
from pydantic import Field

from rvc_bt.plugins.base import PluginParams, Skill


class CountTicksParams(PluginParams):
    ticks: int = Field(3, ge=1, le=100, description="ticks until SUCCESS")


class CountTicks(Skill):
    """Succeeds after `ticks` ticks."""

    Params = CountTicksParams
    requires = ("robot", "counts")

    def start(self) -> None:
        self.context.counts[self.name] = 0

    def step(self) -> Status:
        assert isinstance(self.params, CountTicksParams)
        self.context.counts[self.name] += 1
        return Status.SUCCESS if self.context.counts[self.name] >= self.params.ticks else Status.RUNNING
