"""`summarize_run`'s XY error: where the needle landed, or where navigation left it, and none for a trial
stopped before either (it gave the distance after the abort's retract: 1043 µm for a trial cut at 1.5 s)."""

from __future__ import annotations

import math
from typing import Any

from rvc_bt.evaluation.run_summary import summarize_run


class _Truth:
    """A small fake of `TruthMonitor`'s queries over fixed records (one per step) and events."""

    def __init__(self, records: list[dict[str, Any]], events: list[dict[str, Any]]) -> None:
        self.records, self.events = records, events

    def first_event(self, kind: str) -> dict[str, Any] | None:
        return next((e for e in self.events if e["type"] == kind), None)

    def count(self, kind: str) -> int:
        return sum(1 for e in self.events if e["type"] == kind)

    def record_at(self, stamp_s: float) -> dict[str, Any] | None:
        before = [r for r in self.records if r["stamp_s"] <= stamp_s + 1e-9]
        return before[-1] if before else None

    def nominal_z_at(self, stamp_s: float) -> float | None:
        rec = self.record_at(stamp_s)
        return None if rec is None else rec["nominal_tip_m"][2]

    def rcm_error_max_um(self) -> float | None:
        return None


PX_PER_MM = 100.0
# The tip comes to 2 px from the goal at 1 s, then the abort's retract carries it 100 px away.
RECORDS = [{"stamp_s": 0.5, "tip_px": [150.0, 100.0], "nominal_tip_m": [0, 0, 1e-3]},
           {"stamp_s": 1.0, "tip_px": [102.0, 100.0], "nominal_tip_m": [0, 0, 1e-3]},
           {"stamp_s": 2.0, "tip_px": [200.0, 100.0], "nominal_tip_m": [0, 0, 2e-3]}]


def _xy(shared: dict[str, Any], events: list[dict[str, Any]] | None = None) -> float | None:
    out = summarize_run(_Truth(RECORDS, events or []), {"goal_px": [100.0, 100.0], **shared},  # type: ignore[arg-type]
                        PX_PER_MM)
    return out["xy_error_um"]


def test_without_contact_the_error_is_where_navigation_left_the_tip() -> None:
    assert math.isclose(_xy({"navigated_stamp_s": 1.0}), 20.0)  # 2 px at 100 px/mm


def test_with_a_contact_the_error_is_where_the_needle_landed() -> None:
    assert math.isclose(_xy({}, [{"type": "contact", "stamp_s": 1.0}]), 20.0)


def test_a_trial_stopped_before_navigation_ended_has_no_xy_error() -> None:
    assert _xy({}) is None  # the last record (after the retract) would read 1000 µm
