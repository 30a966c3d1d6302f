"""Choosing γ for the NCC contact detector from labelled lowering traces (the paper used 14 contact events).

A trace is one lowering's per-frame NCC drop with the truth label "in contact yet?" and the Z travel past
contact (µm). γ must sit above every pre-contact drop (no false contact) and below the drop each run
reaches shortly after contact (`within_um`); the margin between the two is the evidence that one γ works.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rvc_bt.errors import UsageError

TRACE_FORMAT = "rvc-bt/contact-lowering-traces"


@dataclass(frozen=True)
class ContactTrace:
    """One lowering: drop per frame (nan where invalid), in-contact label, Z travel past contact (µm)."""

    seed: int
    drops: tuple[float, ...]
    in_contact: tuple[bool, ...]
    travel_um: tuple[float, ...]


@dataclass(frozen=True)
class GammaChoice:
    """The chosen γ, the pre-contact ceiling, the post-contact floor, and how each run would fire at γ."""

    gamma: float
    margin: float  # post_contact_floor - pre_contact_ceiling; > 0 means one γ separates every run
    pre_contact_ceiling: float
    post_contact_floor: float
    within_um: float
    runs: int
    contact_runs: int
    fire_travel_um: tuple[float | None, ...]  # travel past contact when drop first >= γ (None: never)

    @property
    def separates(self) -> bool:
        return self.margin > 0

    def as_dict(self) -> dict[str, Any]:
        return {"gamma": self.gamma, "margin": self.margin, "pre_contact_ceiling": self.pre_contact_ceiling,
                "post_contact_floor": self.post_contact_floor, "within_um": self.within_um, "runs": self.runs,
                "contact_runs": self.contact_runs, "separates": self.separates,
                "fire_travel_um": list(self.fire_travel_um)}


def choose_gamma(traces: list[ContactTrace], within_um: float = 10.0, safety: float = 1.1) -> GammaChoice:
    """γ midway between the highest pre-contact drop and the lowest drop `within_um` after contact.

    When no γ separates them (margin ≤ 0), γ = safety × the pre-contact ceiling: no false contact on these
    runs, at the cost of late or missed detections (reported in `fire_travel_um`).
    """
    pre = [d for t in traces for d, c in zip(t.drops, t.in_contact, strict=True) if not c and math.isfinite(d)]
    if not pre:
        raise UsageError("choose_gamma: no pre-contact frames in the traces")
    ceiling = max(pre)
    post_levels = []
    for t in traces:
        after = [d for d, c, tr in zip(t.drops, t.in_contact, t.travel_um, strict=True)
                 if c and tr <= within_um and math.isfinite(d)]
        if after:
            post_levels.append(max(after))
    if not post_levels:
        raise UsageError(f"choose_gamma: no run has frames within {within_um} µm after contact")
    floor = min(post_levels)
    margin = floor - ceiling
    gamma = 0.5 * (floor + ceiling) if margin > 0 else safety * ceiling
    gamma = min(max(gamma, 1e-3), 0.999)
    fire: list[float | None] = []
    for t in traces:
        hit = next((tr for d, c, tr in zip(t.drops, t.in_contact, t.travel_um, strict=True)
                    if math.isfinite(d) and d >= gamma), None)
        fire.append(hit)
    return GammaChoice(gamma, margin, ceiling, floor, within_um, len(traces), len(post_levels), tuple(fire))


def save_traces(path: str | Path, traces: list[ContactTrace]) -> None:
    """Write traces as JSON (NaN drops as null)."""
    doc = {"format": TRACE_FORMAT, "version": 1, "traces": [
        {"seed": t.seed, "drops": [d if math.isfinite(d) else None for d in t.drops],
         "in_contact": list(t.in_contact), "travel_um": list(t.travel_um)} for t in traces]}
    Path(path).write_text(json.dumps(doc) + "\n")


def load_traces(path: str | Path) -> list[ContactTrace]:
    """Read a trace file written by `save_traces`; UsageError naming the file when it is anything else."""
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except (OSError, ValueError) as exc:  # ValueError: not JSON, or not UTF-8 text
        hint = (" (an .mcap trial recording is not a contact trace: give the JSON trace file that "
                "`rvc-bt calibrate-contact --save F` writes)") if p.suffix == ".mcap" else ""
        raise UsageError(f"{p}: not a readable JSON recording: {exc}{hint}") from None
    if not isinstance(doc, dict) or doc.get("format") != TRACE_FORMAT:
        raise UsageError(f"{p}: expected a {TRACE_FORMAT!r} file (from rvc-bt calibrate-contact --save), got "
                         f"format {doc.get('format') if isinstance(doc, dict) else type(doc).__name__!r}")
    try:
        return [ContactTrace(int(t["seed"]), tuple(math.nan if d is None else float(d) for d in t["drops"]),
                             tuple(bool(c) for c in t["in_contact"]), tuple(float(v) for v in t["travel_um"]))
                for t in doc["traces"]]
    except (KeyError, TypeError, ValueError) as exc:
        raise UsageError(f"{p}: malformed trace ({type(exc).__name__}: {exc})") from None
