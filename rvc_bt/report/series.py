"""What a report plots, pulled out of one recording: tip trajectory, goal, phases, events, scores, metrics,
and the detector thresholds the trial used (from the recording where it says, else the detectors' defaults).

The tip comes from the simulator's truth when the recording has it (`source="truth"`), else from the
robot's kinematics recorded with each state (`source="kinematics"`). Positions in metres, times in seconds
from the first recorded robot state.

The trial's duration is the run's: from the first state to the end of the main tree (`run_trial`'s
`duration_s`, which the run summary in `trial_end` carries); the abort policy's time, when it ran, is
kept apart (`abort_duration_s`). Each sample is labelled with what was going on (`phase_label`): the
running skill, the abort policy's skill, or the gaps — before the first skill, between skills, after the tree.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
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


def _finite(value: Any) -> float | None:
    """`value` as a float when it is a finite number (not a bool), else None."""
    if isinstance(value, int | float) and not isinstance(value, bool) and np.isfinite(value):
        return float(value)
    return None


def _recorded(rec: Recording, key: str) -> float | None:
    """The last finite number `key` in the tree's entries (or the snapshots'), None when none is recorded."""
    for topic in ("/rvc/bt/entries", "/rvc/bt/snapshot"):
        for msg in reversed(rec.series(topic)):
            value = _finite((msg.get("entries") or {}).get(key))
            if value is not None:
                return value
    return None


def _ncc_gamma(rec: Recording) -> Threshold:
    """The contact threshold γ the trial used (`ncc_gamma` in the entries), else the contact detector's default."""
    gamma = _recorded(rec, "ncc_gamma")
    return Threshold(NccSettings().gamma, "detector default") if gamma is None else Threshold(gamma, "recording")


def _default_puncture_threshold() -> Threshold:
    """The puncture rule's default threshold (what `PunctureDetector` uses when given no other rule)."""
    from rvc_bt.puncture.detector import ConfirmationRule  # imports torch: only when a report is drawn

    return Threshold(ConfirmationRule().threshold, "detector default")


def _puncture_threshold(rec: Recording) -> Threshold:
    """The puncture rule's threshold the trial used (`puncture_threshold` in the entries, recorded since
    2026-12-17), else the detector's default."""
    value = _recorded(rec, "puncture_threshold")
    return _default_puncture_threshold() if value is None else Threshold(value, "recording")


# What a sample is labelled when no skill is running (`TrialSeries.phase_label`).
BEFORE = "before the first skill"
BETWEEN = "between skills"
AFTER_TREE = "after the tree"
ABORT_SUFFIX = " (abort policy)"  # appended to the abort policy's skills, e.g. "abort_hold (abort policy)"
ABORT_IDLE = "abort policy, no skill running"
AFTER_ABORT = "after the abort policy"
_FINISHED = ("SUCCESS", "FAILURE")


@dataclass(frozen=True)
class TreeMoment:
    """What one snapshot says: when, which tree (main or the abort policy), the running skill, and whether
    that tree has finished (its root succeeded or failed, or the snapshot is the trial's last, `ended`)."""

    stamp_s: float
    abort: bool
    skill: str  # "" when none is running
    finished: bool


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
    puncture_threshold: Threshold = field(default_factory=_default_puncture_threshold)
    phase_label: list[str] = field(default_factory=list)  # what each sample is, for legends (see BEFORE etc.)
    duration_s: float = 0.0  # first state to the end of the main tree (the run's duration)
    duration_source: Literal["run summary", "recording"] = "recording"
    abort_duration_s: float | None = None  # the abort policy's time, None when it did not run
    variant: str = ""  # the protocol: tree file name and --set overrides, from /rvc/meta
    seed: int | None = None
    complete: bool = True  # False: cut short (no footer); its duration is only a lower bound
    trial_id: str | None = None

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


def tree_moments(rec: Recording) -> list[TreeMoment]:
    """Every snapshot as a TreeMoment, in time order (a snapshot without `phase`, from before the abort
    policy was told apart, counts as the main tree's)."""
    out = []
    for snap in rec.series("/rvc/bt/snapshot"):
        ended = snap.get("ended") is not None  # the last snapshot: its nodes are the tree as it was halted
        finished = ended or (snap.get("nodes") or [{}])[0].get("status") in _FINISHED
        out.append(TreeMoment(float(snap.get("stamp_s", 0.0)), snap.get("phase") == "abort",
                              "" if ended else _running_skill(snap), finished))
    return out


def _label(moment: TreeMoment | None, skill_seen: bool) -> str:
    """The phase label of a sample under `moment` (the latest snapshot at or before it)."""
    if moment is None or (not skill_seen and not moment.abort and not moment.skill):
        return BEFORE
    if moment.skill:
        return moment.skill + (ABORT_SUFFIX if moment.abort else "")
    if moment.abort:
        return AFTER_ABORT if moment.finished else ABORT_IDLE
    return AFTER_TREE if moment.finished else BETWEEN


def phases(t_s: Array, moments: list[TreeMoment]) -> tuple[list[str], list[str]]:
    """(running skill or "", phase label) of each sample time `t_s` (recording clock), from the snapshots.

    A main tree halted by an interrupt is never snapshotted as finished: its last skill's label lasts until
    the abort policy's first snapshot.
    """
    skills, labels = [], []
    j, current, seen = 0, None, False
    for stamp in t_s:
        while j < len(moments) and moments[j].stamp_s <= stamp + 1e-9:
            current = moments[j]
            seen = seen or bool(current.skill)
            j += 1
        skills.append(current.skill if current is not None else "")
        labels.append(_label(current, seen))
    return skills, labels


def tree_durations(state_stamps_s: Array, moments: list[TreeMoment],
                   run_duration_s: float | None) -> tuple[float, Literal["run summary", "recording"], float | None]:
    """(main tree's duration, where it came from, abort policy's duration or None), in seconds.

    The main tree's is the run's own (`run_duration_s`, from trial_end) when recorded; else from the first
    state to the last state before the abort policy's first snapshot, or to the snapshot where the main tree
    finished, or to the last state (a recording cut short while the tree ran). The abort policy's is from its
    first snapshot to the last state.
    """
    if not len(state_stamps_s):
        return (run_duration_s or 0.0), ("run summary" if run_duration_s is not None else "recording"), None
    t0, t_last = float(state_stamps_s[0]), float(state_stamps_s[-1])
    aborts = [m.stamp_s for m in moments if m.abort]
    abort_s = max(0.0, t_last - aborts[0]) if aborts else None
    if run_duration_s is not None:
        return run_duration_s, "run summary", abort_s
    if aborts:
        before = state_stamps_s[state_stamps_s < aborts[0] - 1e-9]
        end = float(before[-1]) if len(before) else aborts[0]
    else:
        end = next((m.stamp_s for m in moments if not m.abort and m.finished), t_last)
    return max(0.0, end - t0), "recording", abort_s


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
    moments = tree_moments(rec)
    phase, labels = phases(t, moments)
    events = _events(rec)
    scores = rec.series("/rvc/perception/scores")

    def col(key: str) -> Array:
        return np.array([np.nan if s.get(key) is None else float(s[key]) for s in scores], float)

    end = rec.events("trial_end")
    metrics = dict(end[-1]["detail"]) if end else {}
    state_stamps = np.array([s["stamp_s"] for s in states], float)
    duration, duration_source, abort_duration = tree_durations(state_stamps, moments,
                                                               _finite(metrics.get("duration_s")))
    return TrialSeries(
        name=name or rec.path.stem, source=source, t_s=t - t0, tip_m=tip, tip_px=tip_px, phase=phase,
        goal_px=goal_px, goal_m=goal_m, px_per_mm=px_per_mm, events={k: v - t0 for k, v in events.items()},
        scores_t_s=np.array([s["stamp_s"] for s in scores], float) - t0, ncc_drop=col("ncc_drop"),
        ncc_score=col("ncc_score"), p_puncture=col("p_puncture"), metrics=metrics, t0_s=t0,
        nominal_z_m=nominal_z, ncc_gamma=_ncc_gamma(rec),
        puncture_threshold=_puncture_threshold(rec), phase_label=labels, duration_s=duration,
        duration_source=duration_source, abort_duration_s=abort_duration, variant=variant_of(meta),
        seed=meta.get("seed") if isinstance(meta.get("seed"), int) else None, complete=rec.complete,
        trial_id=meta.get("trial_id") if isinstance(meta.get("trial_id"), str) else None)


def variant_of(meta: dict[str, Any]) -> str:
    """The protocol a recording ran, as a label: its tree's file name and its `--set` overrides (trials of one
    label are one variant: the comparison's statistics are per variant)."""
    tree = meta.get("tree")
    name = Path(str(tree)).name if tree else "unknown tree"
    overrides = meta.get("overrides") or []
    return name + "".join(f" --set {o}" for o in overrides if isinstance(o, str))


# Events keyed by who saw them: the simulator's truth by type ("contact"), the executive's detections as
# "<type>_detected", and e-stops by type ("estop", "estop_released": whoever sent them).
_BY_TYPE = ("estop", "estop_released")


def _events(rec: Recording) -> dict[str, float]:
    """The first time (recording clock) of each kind of event, the trial end left out."""
    events: dict[str, float] = {}
    for ev in rec.series("/rvc/events"):
        if ev["type"] == "trial_end":
            continue
        by_type = ev["source"] == "sim" or ev["type"] in _BY_TYPE
        events.setdefault(ev["type"] if by_type else f"{ev['type']}_detected", float(ev["stamp_s"]))
    return events
