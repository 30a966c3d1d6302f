"""What a report plots, pulled out of one recording: tip trajectory, goal, phases, events, scores, metrics,
and the detector thresholds the trial used (from the recording where it says, else the detectors' defaults).

The tip comes from the simulator's truth when the recording has it (`source="truth"`), else from the
robot's kinematics recorded with each state (`source="kinematics"`). Positions in metres, times in seconds
from the first recorded robot state.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from rvc_bt.errors import UsageError
from rvc_bt.perception.contact_ncc import NccSettings
from rvc_bt.recording.reader import Recording

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Threshold:
    """A detector threshold as drawn on the scores figure, and where its value came from."""

    value: float
    source: Literal["recording", "detector default"]  # what the trial used, or the recording does not say

    @property
    def note(self) -> str:
        return "from the recording" if self.source == "recording" else "detector default; not in the recording"


def _ncc_gamma(rec: Recording) -> Threshold:
    """The contact threshold γ the trial used: the last `ncc_gamma` in the tree's entries (or the snapshots'),
    else the contact detector's default."""
    for topic in ("/rvc/bt/entries", "/rvc/bt/snapshot"):
        for msg in reversed(rec.series(topic)):
            gamma = (msg.get("entries") or {}).get("ncc_gamma")
            if isinstance(gamma, (int, float)) and not isinstance(gamma, bool) and np.isfinite(gamma):
                return Threshold(float(gamma), "recording")
    return Threshold(NccSettings().gamma, "detector default")


def _puncture_threshold() -> Threshold:
    """The puncture rule's threshold: recordings do not carry it yet, so the detector's default (which the
    executive uses: `PunctureDetector` gets no other rule)."""
    from rvc_bt.puncture.detector import ConfirmationRule  # imports torch: only when a report is drawn

    return Threshold(ConfirmationRule().threshold, "detector default")


@dataclass
class TrialSeries:
    """One trial, ready to plot (arrays share the time base `t_s`)."""

    name: str
    source: str  # "truth" or "kinematics"
    t_s: Array
    tip_m: Array  # N x 3
    tip_px: Array | None  # N x 2 (truth only)
    phase: list[str]  # the running skill at each sample ("" before the first)
    goal_px: tuple[float, float] | None
    goal_m: tuple[float, float] | None
    px_per_mm: float
    events: dict[str, float] = field(default_factory=dict)  # "contact", "puncture" (true), "contact_detected"...
    scores_t_s: Array = field(default_factory=lambda: np.zeros(0))
    ncc_drop: Array = field(default_factory=lambda: np.zeros(0))
    ncc_score: Array = field(default_factory=lambda: np.zeros(0))
    p_puncture: Array = field(default_factory=lambda: np.zeros(0))
    metrics: dict[str, Any] = field(default_factory=dict)
    t0_s: float = 0.0
    nominal_z_m: Array | None = None  # the commanded (kinematic) tip height: what overshoot is measured on
    ncc_gamma: Threshold = field(default_factory=lambda: Threshold(NccSettings().gamma, "detector default"))
    puncture_threshold: Threshold = field(default_factory=_puncture_threshold)

    @property
    def z_m(self) -> Array:
        """Tip height used for Z travel: the kinematic tip (as run_summary does), else the measured one."""
        return self.nominal_z_m if self.nominal_z_m is not None else self.tip_m[:, 2]

    def navigation(self) -> NDArray[np.bool_]:
        """Which samples belong to navigation: those before the first phase past it (the samples after the
        tree has finished have no running skill either, and are not navigation)."""
        later = np.flatnonzero(~np.isin(np.array(self.phase), ("", "navigate")))
        return np.arange(len(self.phase)) < (later[0] if later.size else len(self.phase))

    def z_at(self, t_s: float) -> float:
        """Tip height (m) at the sample nearest `t_s`."""
        return float(self.z_m[int(np.argmin(np.abs(self.t_s - t_s)))])

    def speed_mm_s(self) -> Array:
        """Tip speed from finite differences (mm/s), same length as `t_s`."""
        if len(self.t_s) < 2:
            return np.zeros(len(self.t_s))
        v = np.gradient(self.tip_m, self.t_s, axis=0)
        return np.linalg.norm(v, axis=1) * 1e3

    def error_to_goal_um(self) -> Array | None:
        """XY distance from tip to goal over time (µm), in the image when the truth gives tip pixels."""
        if self.goal_px is None:
            return None
        if self.tip_px is not None:
            d_px = np.hypot(self.tip_px[:, 0] - self.goal_px[0], self.tip_px[:, 1] - self.goal_px[1])
            return d_px / self.px_per_mm * 1e3
        assert self.goal_m is not None
        return np.hypot(self.tip_m[:, 0] - self.goal_m[0], self.tip_m[:, 1] - self.goal_m[1]) * 1e6

    def overshoot_um(self, kind: str) -> float | None:
        """Z travel from the true event to where the tree stopped on its detection (µm); None if either is missing."""
        true_t, detected_t = self.events.get(kind), self.events.get(f"{kind}_detected")
        if true_t is None or detected_t is None:
            return None
        return (self.z_at(true_t) - self.z_at(detected_t)) * 1e6

    def extra_z_um(self, kind: str, until_s: float | None = None) -> tuple[Array, Array] | None:
        """(time after the true event, descent below the event height in µm) for the 'extra Z travel' plot."""
        t_event = self.events.get(kind)
        if t_event is None:
            return None
        after = (self.t_s >= t_event) & (self.t_s <= (np.inf if until_s is None else until_s))
        return self.t_s[after] - t_event, (self.z_at(t_event) - self.z_m[after]) * 1e6


def _running_skill(snapshot: dict[str, Any]) -> str:
    running = [n["name"] for n in snapshot.get("nodes", [])
               if n.get("kind") == "skill" and n.get("status") == "RUNNING"]
    return running[-1] if running else ""


def trial_series(rec: Recording, name: str | None = None) -> TrialSeries:
    """Extract the plotted series from a recording (UsageError when it holds no trajectory at all)."""
    meta = rec.meta
    headers = rec.frames
    px_per_mm = float(meta.get("px_per_mm") or (headers[0]["px_per_mm"] if headers else 136.33))
    width = int(headers[0]["width"]) if headers else 640
    height = int(headers[0]["height"]) if headers else 480
    truth = rec.series("/rvc/sim/truth")
    states = rec.series("/rvc/robot/state")
    if truth:
        source = "truth"
        t = np.array([r["stamp_s"] for r in truth], float)
        tip = np.array([r["tip_m"] for r in truth], float)
        tip_px: Array | None = np.array([r["tip_px"] for r in truth], float)
        nominal_z: Array | None = np.array([r["nominal_tip_m"][2] for r in truth], float)
    else:
        with_tip = [s for s in states if s.get("tip_m")]
        if not with_tip:
            raise UsageError(f"{rec.path}: no trajectory (neither /rvc/sim/truth nor tip_m in /rvc/robot/state)")
        source = "kinematics"
        t = np.array([s["stamp_s"] for s in with_tip], float)
        tip = np.array([s["tip_m"] for s in with_tip], float)
        tip_px = None
        nominal_z = None
    t0 = float(states[0]["stamp_s"]) if states else float(t[0])
    entries = rec.series("/rvc/bt/entries")
    goal = next((e["entries"]["goal_px"] for e in reversed(entries) if e["entries"].get("goal_px")), None)
    goal = goal or meta.get("goal_px")
    goal_px = (float(goal[0]), float(goal[1])) if goal else None
    goal_m = None
    if goal_px is not None:
        px_per_m = px_per_mm * 1e3
        goal_m = ((goal_px[0] - (width - 1) / 2) / px_per_m, -(goal_px[1] - (height - 1) / 2) / px_per_m)
    snaps = [(float(s.get("stamp_s", 0.0)), _running_skill(s)) for s in rec.series("/rvc/bt/snapshot")]
    phase, j, current = [], 0, ""
    for stamp in t:
        while j < len(snaps) and snaps[j][0] <= stamp + 1e-9:
            current = snaps[j][1]
            j += 1
        phase.append(current)
    events: dict[str, float] = {}
    for ev in rec.series("/rvc/events"):
        key = ev["type"] if ev["source"] == "sim" else f"{ev['type']}_detected"
        if ev["type"] == "trial_end":
            continue
        events.setdefault(key, float(ev["stamp_s"]))
    scores = rec.series("/rvc/perception/scores")

    def col(key: str) -> Array:
        return np.array([np.nan if s.get(key) is None else float(s[key]) for s in scores], float)

    end = rec.events("trial_end")
    metrics = dict(end[-1]["detail"]) if end else {}
    return TrialSeries(
        name=name or rec.path.stem, source=source, t_s=t - t0, tip_m=tip, tip_px=tip_px, phase=phase,
        goal_px=goal_px, goal_m=goal_m, px_per_mm=px_per_mm, events={k: v - t0 for k, v in events.items()},
        scores_t_s=np.array([s["stamp_s"] for s in scores], float) - t0, ncc_drop=col("ncc_drop"),
        ncc_score=col("ncc_score"), p_puncture=col("p_puncture"), metrics=metrics, t0_s=t0,
        nominal_z_m=nominal_z, ncc_gamma=_ncc_gamma(rec))
