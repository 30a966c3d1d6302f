"""Ground-truth evaluation of one run (simulator only): listens on the truth key while the executive runs,
then computes docs/design.md's `run` metrics. The executive never reads this; only the summary does.
"""

from __future__ import annotations

import contextlib
import math
import threading
from typing import Any

import numpy as np
import zenoh

from rvc_bt.transport.codec import JsonMessage, decode
from rvc_bt.transport.keys import Keys


class TruthMonitor:
    """Collects the simulator's truth records (per control step) and events.

    The Zenoh callback only keeps the raw payload; decoding waits for the first query. The callback runs
    on the thread that then delivers the robot state the executive waits for, so a JSON parse there
    (~0.1 ms, 0.3 ms at p99) sat on the frame → command path of every embedded run.
    """

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        self._lock = threading.Lock()
        self._records: list[dict[str, Any]] = []
        self._events: list[dict[str, Any]] = []
        self._raw: list[bytes] = []
        self.malformed = 0
        self._sub = session.declare_subscriber(keys.sim_truth, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            raw = sample.payload.to_bytes()
        except Exception:  # a payload Zenoh cannot hand over counts as malformed, never raises here
            raw = b""
        with self._lock:
            self._raw.append(raw)

    def _decoded(self) -> None:
        """Decode what arrived since the last query. Caller holds `_lock`."""
        for raw in self._raw:
            message = decode(raw, JsonMessage)
            if not isinstance(message, JsonMessage):
                self.malformed += 1
            elif message.kind == "truth":
                if _truth_problem(message.data) is not None:  # a well-formed envelope around a bad record
                    self.malformed += 1
                    continue
                self._records.append(message.data)
                self._events.extend(message.data.get("events", []))
        self._raw.clear()

    @property
    def records(self) -> list[dict[str, Any]]:
        with self._lock:
            self._decoded()
            return list(self._records)

    @property
    def events(self) -> list[dict[str, Any]]:
        with self._lock:
            self._decoded()
            return list(self._events)

    def close(self) -> None:
        with contextlib.suppress(zenoh.ZError):  # the session closed first
            self._sub.undeclare()

    def first_event(self, kind: str) -> dict[str, Any] | None:
        return next((e for e in self.events if e.get("type") == kind), None)

    def count(self, kind: str) -> int:
        return sum(1 for e in self.events if e.get("type") == kind)

    def record_at(self, stamp_s: float) -> dict[str, Any] | None:
        """The truth record of the step stamped `stamp_s` (or the last one before it)."""
        best = None
        for rec in self.records:
            if rec.get("stamp_s", math.inf) <= stamp_s + 1e-9:
                best = rec
        return best

    def nominal_z_at(self, stamp_s: float) -> float | None:
        rec = self.record_at(stamp_s)
        return None if rec is None else float(rec["nominal_tip_m"][2])

    def rcm_error_max_um(self) -> float | None:
        values = [float(r["rcm_error_m"]) for r in self.records if r.get("rcm_error_m") is not None]
        return max(values) * 1e6 if values else None


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _is_vector(value: Any, n: int) -> bool:
    return isinstance(value, list) and len(value) == n and all(_is_number(v) for v in value)


def _truth_problem(data: dict[str, Any]) -> str | None:
    """What is wrong with a truth record's fields that `summarize_run` reads (None when nothing is): a record
    that fails here is counted as malformed and skipped, so it cannot fail the trial's summary."""
    if not _is_number(data.get("stamp_s")):
        return "stamp_s: expected a number"
    if not _is_vector(data.get("nominal_tip_m"), 3):
        return "nominal_tip_m: expected 3 numbers"
    if data.get("tip_px") is not None and not _is_vector(data["tip_px"], 2):
        return "tip_px: expected 2 numbers or null"
    if data.get("rcm_error_m") is not None and not _is_number(data["rcm_error_m"]):
        return "rcm_error_m: expected a number or null"
    events = data.get("events", [])
    if not isinstance(events, list) or not all(isinstance(e, dict) and isinstance(e.get("type"), str)
                                               and _is_number(e.get("stamp_s")) for e in events):
        return "events: expected a list of {type, stamp_s, ...}"
    return None


def summarize_run(truth: TruthMonitor, shared: dict[str, Any], px_per_mm: float) -> dict[str, Any]:
    """XY error at the true contact, contact and puncture overshoot along Z, events, RCM error."""
    out: dict[str, Any] = {"xy_error_um": None, "contact_overshoot_um": None, "puncture_overshoot_um": None}
    goal = shared.get("goal_px")
    contact = truth.first_event("contact")
    # Where the needle landed (the true first contact); without contact, where navigation left it; a trial
    # stopped before either has none (the last record would be after the abort's retract, far off).
    when = contact["stamp_s"] if contact else shared.get("navigated_stamp_s")
    if goal is not None and when is not None:
        rec = truth.record_at(when)
        if rec is not None and rec.get("tip_px") is not None:
            error_px = float(np.hypot(rec["tip_px"][0] - goal[0], rec["tip_px"][1] - goal[1]))
            out["xy_error_um"] = error_px / px_per_mm * 1e3
    if contact is not None and "contact_stamp_s" in shared:
        z_true = truth.nominal_z_at(contact["stamp_s"])
        z_stop = truth.nominal_z_at(shared["contact_stamp_s"])
        if z_true is not None and z_stop is not None:
            out["contact_overshoot_um"] = (z_true - z_stop) * 1e6
    puncture = truth.first_event("puncture")
    if puncture is not None and "puncture_stamp_s" in shared:
        z_true = truth.nominal_z_at(puncture["stamp_s"])
        z_stop = truth.nominal_z_at(shared["puncture_stamp_s"])
        if z_true is not None and z_stop is not None:
            out["puncture_overshoot_um"] = (z_true - z_stop) * 1e6
    out["contact_detected_before_true_contact"] = bool(
        "contact_stamp_s" in shared and (contact is None or shared["contact_stamp_s"] < contact["stamp_s"] - 1e-9))
    out["puncture_detected_before_true_puncture"] = bool(
        "puncture_stamp_s" in shared and (puncture is None or shared["puncture_stamp_s"] < puncture["stamp_s"] - 1e-9))
    out["punctures"] = truth.count("puncture")
    out["double_puncture"] = truth.count("double_puncture") > 0
    out["tissue_damage"] = truth.count("tissue_damage") > 0
    out["rcm_error_max_um"] = truth.rcm_error_max_um()
    return out
