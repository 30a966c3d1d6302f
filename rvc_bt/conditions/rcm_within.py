"""RCMWithin: the needle shaft passes through the trocar point within a tolerance (from kinematics)."""

from __future__ import annotations

import numpy as np
from pydantic import Field

from rvc_bt.plugins.base import Condition, PluginParams


class RCMWithinParams(PluginParams):
    tolerance_um: float = Field(10.0, gt=0, le=500, description="allowed shaft-to-trocar distance (µm)")


class RCMWithin(Condition):
    """Holds while the needle shaft passes through the trocar point within tolerance (kinematics)."""

    Params = RCMWithinParams
    params: RCMWithinParams
    requires = ("robot", "model")

    def check(self) -> tuple[bool, str]:
        ctx = self.context
        error_um = float(np.linalg.norm(ctx.model.rcm_error(ctx.kinematics()))) * 1e6
        if error_um > self.params.tolerance_um:
            return False, f"RCM error {error_um:.1f} µm > {self.params.tolerance_um:.1f} µm"
        return True, f"RCM error {error_um:.2f} µm"
