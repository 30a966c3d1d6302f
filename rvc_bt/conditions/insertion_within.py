"""InsertionWithin: the depth inserted since the insertion started stays within a budget."""

from __future__ import annotations

import numpy as np
from pydantic import Field

from rvc_bt.plugins.base import Condition, PluginParams


class InsertionWithinParams(PluginParams):
    max_depth_um: float = Field(300.0, gt=0, le=2000, description="insertion depth budget (µm)")


class InsertionWithin(Condition):
    """Holds while the depth inserted since the insertion started stays within `max_depth_um`."""

    Params = InsertionWithinParams
    params: InsertionWithinParams
    requires = ("robot", "model")

    def check(self) -> tuple[bool, str]:
        ctx = self.context
        start = ctx.shared.get("insertion_start_m")
        axis = ctx.shared.get("insertion_axis")
        if start is None or axis is None:
            return True, "not inserting"
        depth_um = float((ctx.kinematics().tip_m - np.asarray(start)) @ np.asarray(axis)) * 1e6
        if depth_um > self.params.max_depth_um:
            return False, f"inserted {depth_um:.0f} µm > {self.params.max_depth_um:.0f} µm"
        return True, f"inserted {depth_um:.0f} µm"
