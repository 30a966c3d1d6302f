"""FrameFresh: the newest camera frame is no older than a bound (in the robot's clock)."""

from __future__ import annotations

from pydantic import Field

from rvc_bt.plugins.base import Condition, PluginParams


class FrameFreshParams(PluginParams):
    max_age_ms: float = Field(100.0, gt=0, le=5000, description="a frame older than this fails (ms)")


class FrameFresh(Condition):
    """Holds while the newest camera frame is no older than `max_age_ms` (robot clock)."""

    Params = FrameFreshParams
    params: FrameFreshParams

    def check(self) -> tuple[bool, str]:
        age_s = self.context.now_s - self.context.perception.frame_stamp_s
        if age_s * 1e3 > self.params.max_age_ms:
            return False, f"newest frame {age_s * 1e3:.0f} ms old (limit {self.params.max_age_ms:.0f} ms)"
        return True, f"frame {age_s * 1e3:.0f} ms old"
