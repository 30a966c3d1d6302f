"""ContactDetected: the NCC contact detector has fired during the last lowering."""

from __future__ import annotations

from rvc_bt.plugins.base import Condition


class ContactDetected(Condition):
    """Holds once the NCC contact detector has fired during the last lowering."""

    def check(self) -> tuple[bool, str]:
        if self.context.shared.get("contact_detected"):
            return True, "contact detected"
        reading = self.context.perception.contact
        if reading is not None and reading.contact:
            return True, f"contact (NCC drop {reading.drop:.3f})"
        return False, "no contact"
