"""RobotOK: the robot's state is fresh and it is not stopped by an e-stop."""

from __future__ import annotations

from pydantic import Field

from rvc_bt.plugins.base import Condition, PluginParams


class RobotOKParams(PluginParams):
    max_age_ms: float = Field(100.0, gt=0, le=5000, description="state older than this (wall ms) fails")


class RobotOK(Condition):
    """Holds while the robot's state is fresh and no e-stop has stopped it."""

    Params = RobotOKParams
    params: RobotOKParams
    requires = ("robot",)

    def check(self) -> tuple[bool, str]:
        state = self.context.robot.state
        if state is None:
            return False, "no robot state"
        if state.mode == "estopped":
            return False, "robot e-stopped"
        age = self.context.robot.state_age_wall_s()
        if age * 1e3 > self.params.max_age_ms:
            return False, f"robot state {age * 1e3:.0f} ms old (limit {self.params.max_age_ms:.0f} ms)"
        return True, "robot ok"
