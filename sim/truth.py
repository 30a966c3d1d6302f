"""Ground truth the simulator publishes on `sim_truth` each control step, and the running metrics in it.

Only evaluation reads it (run summary, bench, report); the executive never does. One record per step:
step, stamp_s, frame_seq, tip_m (actual), nominal_tip_m, tip_px, needle_state, force_n, rcm_error_m,
events new this step, and metrics (z travel of the nominal tip after the first contact / puncture).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sim.shallow_copy import shallow_copy
from sim.tissue import TissueEvent, TissueStep

Array = NDArray[np.float64]


def _vec(v: Array) -> list[float]:
    if isinstance(v, np.ndarray) and v.dtype == np.float64:
        return v.tolist()  # the same Python floats, without a float() call per element
    return [float(x) for x in v]


@dataclass
class TruthMetrics:
    """Running evaluation metrics; z travel counts the deepest descent (eye frame) below the event height."""

    first_contact_s: float | None = None
    first_contact_z_m: float | None = None
    first_contact_vein: int | None = None
    first_puncture_s: float | None = None
    first_puncture_z_m: float | None = None
    z_travel_after_contact_m: float = 0.0
    z_travel_after_puncture_m: float = 0.0
    counts: dict[str, int] = field(default_factory=lambda: {
        "contact": 0, "puncture": 0, "double_puncture": 0, "tissue_damage": 0})
    max_rcm_error_m: float = 0.0
    max_force_n: float = 0.0

    def clone(self) -> TruthMetrics:
        """A copy that updates on its own: the counts dict copied, every other field is a number."""
        twin = shallow_copy(self)
        twin.counts = dict(self.counts)
        return twin

    def update(self, nominal_eye_m: Array, physics: TissueStep, stamp_s: float, rcm_error_m: float) -> None:
        """Fold in one step: events first (so travel starts counting at the event step), then travel."""
        z = float(nominal_eye_m[2])
        for event in physics.events:
            self.counts[event.type] += 1
            if event.type == "contact" and self.first_contact_s is None:
                self.first_contact_s, self.first_contact_z_m = stamp_s, z
                self.first_contact_vein = event.vein
            if event.type == "puncture" and self.first_puncture_s is None:
                self.first_puncture_s, self.first_puncture_z_m = stamp_s, z
        if self.first_contact_z_m is not None:
            self.z_travel_after_contact_m = max(self.z_travel_after_contact_m, self.first_contact_z_m - z)
        if self.first_puncture_z_m is not None:
            self.z_travel_after_puncture_m = max(self.z_travel_after_puncture_m, self.first_puncture_z_m - z)
        self.max_rcm_error_m = max(self.max_rcm_error_m, rcm_error_m)
        self.max_force_n = max(self.max_force_n, physics.force_n)

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "first_contact_s": self.first_contact_s, "first_contact_vein": self.first_contact_vein,
            "first_puncture_s": self.first_puncture_s,
            "z_travel_after_contact_m": self.z_travel_after_contact_m,
            "z_travel_after_puncture_m": self.z_travel_after_puncture_m,
            "counts": dict(self.counts), "max_rcm_error_m": self.max_rcm_error_m,
            "max_force_n": self.max_force_n,
        }


def event_record(event: TissueEvent, eye_offset_m: Array) -> dict[str, Any]:
    """An event as published: tip in the world frame (the physics reports it in the eye frame)."""
    record = event.as_dict()
    record["tip_m"] = _vec(np.asarray(event.tip_m) + eye_offset_m)
    return record


def truth_record(*, step: int, stamp_s: float, frame_seq: int, tip_m: Array, nominal_tip_m: Array,
                 tip_px: tuple[float, float], physics: TissueStep, rcm_error_m: float, eye_offset_m: Array,
                 metrics: TruthMetrics) -> dict[str, Any]:
    """The data of one JsonMessage(kind="truth"); world-frame positions in metres."""
    return {
        "step": step, "stamp_s": stamp_s, "frame_seq": frame_seq,
        "tip_m": _vec(tip_m), "nominal_tip_m": _vec(nominal_tip_m),
        "tip_px": [float(tip_px[0]), float(tip_px[1])],
        "needle_state": physics.state, "force_n": float(physics.force_n), "vein": physics.vein,
        "rcm_error_m": float(rcm_error_m), "eye_offset_m": _vec(eye_offset_m),
        "events": [event_record(e, eye_offset_m) for e in physics.events],
        "metrics": metrics.as_dict(),
    }
