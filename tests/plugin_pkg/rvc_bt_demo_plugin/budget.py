"""TickBudget: a condition that holds while the ticks counted in `context.shared["ticks"]` stay below
`max_ticks`."""

from __future__ import annotations

from pydantic import Field

from rvc_bt.plugins.base import Condition, PluginParams


class TickBudgetParams(PluginParams):
    max_ticks: int = Field(10, ge=1, le=1000, description="fails from this tick on")


class TickBudget(Condition):
    """Holds while fewer than `max_ticks` ticks have passed."""

    Params = TickBudgetParams
    requires = ("shared",)

    def check(self) -> tuple[bool, str]:
        assert isinstance(self.params, TickBudgetParams)
        used = sum(self.context.shared.get("ticks", {}).values())
        return used < self.params.max_ticks, f"{used}/{self.params.max_ticks} ticks"
