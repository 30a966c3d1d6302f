"""What a robot device serves on its description queryable: URDF, trocar point, tool frames and limits."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rvc_bt.errors import RobotModelError


@dataclass(frozen=True)
class ToolFrames:
    """Names of the frames the controller needs; each frame's local +X runs along its needle segment."""

    tip: str = "needle_tip"
    elbow: str = "needle_elbow"
    shaft: str = "needle_shaft"


@dataclass(frozen=True)
class RobotDescription:
    """A robot as the executive learns it at run time (ROS's robot_description plus the RCM)."""

    urdf: str
    trocar_m: tuple[float, float, float]
    frames: ToolFrames = field(default_factory=ToolFrames)
    accel_limits: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if not self.urdf.strip():
            raise RobotModelError("robot description: the URDF text is empty")
        trocar = np.asarray(self.trocar_m, dtype=float)
        if trocar.shape != (3,) or not np.all(np.isfinite(trocar)):
            raise RobotModelError(f"robot description: trocar_m must be 3 finite numbers, got {self.trocar_m!r}")
        if any((not np.isfinite(a)) or a <= 0 for a in self.accel_limits):
            raise RobotModelError(
                f"robot description: accel_limits must be positive and finite, got {self.accel_limits!r}"
            )
