"""PunctureDetected: the puncture CNN has confirmed a puncture during the last insertion."""

from __future__ import annotations

from rvc_bt.plugins.base import Condition


class PunctureDetected(Condition):
    """Holds once the puncture CNN has confirmed a puncture during the last insertion."""

    def check(self) -> tuple[bool, str]:
        p = self.context.perception
        if self.context.shared.get("puncture_detected") or p.puncture_detected:
            return True, "puncture detected"
        prob = p.puncture_probability
        return False, f"no puncture (p {prob:.2f})" if prob is not None else "no puncture"
