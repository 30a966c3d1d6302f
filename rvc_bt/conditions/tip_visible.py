"""TipVisible: the tip tracker sees the needle tip with at least a given confidence."""

from __future__ import annotations

from pydantic import Field

from rvc_bt.plugins.base import Condition, PluginParams


class TipVisibleParams(PluginParams):
    min_confidence: float = Field(0.3, ge=0, le=1, description="required tracker confidence")


class TipVisible(Condition):
    """Holds while the tip tracker sees the needle tip with at least the given confidence."""

    Params = TipVisibleParams
    params: TipVisibleParams

    def check(self) -> tuple[bool, str]:
        tip = self.context.perception.tip
        if tip is None or tip.uv_px is None:
            return False, "tip not visible"
        if tip.confidence < self.params.min_confidence:
            return False, f"tip confidence {tip.confidence:.2f} < {self.params.min_confidence:.2f}"
        return True, f"tip at ({tip.uv_px[0]:.1f}, {tip.uv_px[1]:.1f}) px"
