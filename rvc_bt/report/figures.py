"""PNG figures of one trial in the style of the paper's Fig. 3, and of its detector scores.

`trial_figure`: XY navigation trajectory with the goal, 3D trajectory, the insertion seen from the side,
extra Z travel after contact and after puncture, error to goal over time, tip speed during navigation and
insertion. `scores_figure`: NCC drop and p(puncture) over time with the thresholds the trial used and the
events. `draw_trial` / `draw_scores` build the same figures without writing them (to inspect the layout).

Phases are coloured by what each sample was (`TrialSeries.phase_label`): the main tree's skills, the abort
policy's skills in colours of their own, and the gaps between them. Axes never use matplotlib's offset
notation (a spread of nanometres read "1e-6+5.6098e-1"), and a panel with nothing to draw says why.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on these machines
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from matplotlib.layout_engine import ConstrainedLayoutEngine
from matplotlib.ticker import MaxNLocator, ScalarFormatter

from rvc_bt.report.series import ABORT_IDLE, ABORT_SUFFIX, AFTER_ABORT, AFTER_TREE, BEFORE, BETWEEN, TrialSeries

_EVENT_STYLE = {"contact": ("tab:orange", "true contact"), "puncture": ("tab:red", "true puncture"),
                "contact_detected": ("tab:orange", "contact detected"),
                "puncture_detected": ("tab:red", "puncture detected"), "navigated": ("tab:green", "navigated"),
                "double_puncture": ("magenta", "double puncture (true)"),
                "tissue_damage": ("black", "tissue damage (true)"), "estop": ("darkred", "e-stop"),
                "estop_released": ("seagreen", "e-stop released")}
_PHASE_COLOR = {"navigate": "tab:blue", "lower": "tab:orange", "insert": "tab:red", "infuse": "tab:purple",
                "retract": "tab:gray", BEFORE: "black", BETWEEN: "tab:olive", AFTER_TREE: "tab:cyan",
                ABORT_IDLE: "rosybrown", AFTER_ABORT: "darkkhaki"}
_ABORT_COLORS = ("tab:brown", "tab:pink", "darkgoldenrod", "deeppink")  # the abort policy's skills, in turn
_OTHER_COLORS = ("tab:green", "teal", "slateblue", "olivedrab")  # main-tree skills not named above


def _phase_colors(labels: list[str]) -> dict[str, str]:
    """A colour for each phase label, in order of appearance: abort-policy skills never share the main
    tree's colours nor the gaps' (black is "before the first skill" only)."""
    colors: dict[str, str] = {}
    aborts = others = 0
    for label in dict.fromkeys(labels):
        if label in _PHASE_COLOR:
            colors[label] = _PHASE_COLOR[label]
        elif label.endswith(ABORT_SUFFIX):
            colors[label] = _ABORT_COLORS[aborts % len(_ABORT_COLORS)]
            aborts += 1
        else:
            colors[label] = _OTHER_COLORS[others % len(_OTHER_COLORS)]
            others += 1
    return colors


def _abort_span(ax: plt.Axes, s: TrialSeries) -> None:
    """Shade the time the abort policy ran (its skills and its idle or finished samples), labelled."""
    abort = [t for t, label in zip(s.t_s, s.phase_label, strict=True)
             if label.endswith(ABORT_SUFFIX) or label in (ABORT_IDLE, AFTER_ABORT)]
    if abort:
        ax.axvspan(abort[0], abort[-1], color=_ABORT_COLORS[0], alpha=0.12, lw=0, label="abort policy")


def _note(ax: plt.Axes, text: str) -> None:
    """Say in an empty panel why it is empty."""
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", fontsize=9, color="0.35")


def plain_ticks(ax: plt.Axes, x_min_span: float | None = None, y_min_span: float | None = None) -> None:
    """Plain tick labels (no "1e-6+5.6098e-1" offset notation) and, where the data span less than
    `x_min_span` / `y_min_span` (axis units), limits that wide around their middle: a flat line or a
    1e-9 µm spread is drawn as what it is, not blown up to fill the panel."""
    for axis in (ax.xaxis, ax.yaxis):
        formatter = axis.get_major_formatter()
        if isinstance(formatter, ScalarFormatter):  # not a log axis nor box labels
            formatter.set_useOffset(False)
            formatter.set_scientific(False)
    for span, get, set_ in ((x_min_span, ax.get_xlim, ax.set_xlim), (y_min_span, ax.get_ylim, ax.set_ylim)):
        if span is None:
            continue
        low, high = get()
        if high - low < span:
            middle = (low + high) / 2
            set_(middle - span / 2, middle + span / 2)


def _legend(ax: plt.Axes, **kwargs: float) -> None:
    """A legend when something on `ax` is labelled (a cut-short trial may have drawn nothing; matplotlib
    would warn about an empty legend)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(**kwargs)


def _mark_events(ax: plt.Axes, s: TrialSeries, kinds: tuple[str, ...]) -> None:
    for kind in kinds:
        if kind in s.events:
            color, label = _EVENT_STYLE[kind]
            ax.axvline(s.events[kind], color=color, ls="--" if kind.endswith("_detected") else "-", lw=1,
                       label=label)


def trial_figure(s: TrialSeries, path: Path) -> Path:
    """Write the Fig. 3-style overview of one trial to `path` (PNG) and return it."""
    fig = draw_trial(s)
    fig.savefig(path)  # at the figure's own dpi: the layout was computed for it
    plt.close(fig)
    return path


def draw_trial(s: TrialSeries) -> Figure:
    """The Fig. 3-style overview of one trial (the caller closes it)."""
    # The 3D panel's z label is its rightmost text and lands right beside the side view's y label: a gap
    # between the panels (w_pad, inches each side; default 3 pt), a wider column and a smaller cube part them.
    fig = plt.figure(figsize=(16, 9), dpi=110, layout=ConstrainedLayoutEngine(w_pad=0.15))
    grid = fig.add_gridspec(2, 4, width_ratios=(1.0, 1.15, 1.0, 1.0))
    um = 1e6
    phases = np.array(s.phase)
    nav = s.navigation()
    working = np.isin(phases, ("lower", "insert", "infuse"))  # lowering to the end of the hold
    # (a) XY navigation trajectory with the goal
    ax = fig.add_subplot(grid[0, 0])
    ax.plot(s.tip_m[nav, 0] * 1e3, s.tip_m[nav, 1] * 1e3, color="tab:blue", lw=1.2, label="tip (navigation)")
    ax.plot(s.tip_m[0, 0] * 1e3, s.tip_m[0, 1] * 1e3, "o", color="k", ms=4, label="start")
    if s.goal_m is not None:
        ax.plot(s.goal_m[0] * 1e3, s.goal_m[1] * 1e3, "*", color="tab:green", ms=14, label="goal")
    ax.set(xlabel="x (mm)", ylabel="y (mm)", title="XY navigation trajectory")
    plain_ticks(ax)
    ax.set_aspect("equal", adjustable="datalim")
    _legend(ax, fontsize=7)
    # (b) 3D trajectory coloured by phase
    ax3 = fig.add_subplot(grid[0, 1], projection="3d")
    labels = np.array(s.phase_label)
    colors = _phase_colors(s.phase_label)
    for name, color in colors.items():
        mask = labels == name
        ax3.plot(s.tip_m[mask, 0] * 1e3, s.tip_m[mask, 1] * 1e3, s.tip_m[mask, 2] * 1e3, ".", ms=1.5,
                 color=color, label=name)
    ax3.set(xlabel="x (mm)", ylabel="y (mm)", zlabel="z (mm)", title="3D trajectory")
    ax3.set_box_aspect(None, zoom=0.82)
    for axis in (ax3.xaxis, ax3.yaxis, ax3.zaxis):
        axis.set_major_locator(MaxNLocator(4))  # the default crowds a small cube's tick labels together
        axis.labelpad = 8  # clear of the tick labels
    ax3.ticklabel_format(useOffset=False)
    _legend(ax3, fontsize=6, markerscale=5)
    # (c) the insertion from the side: z against x around contact and puncture
    ax = fig.add_subplot(grid[0, 2])
    t_contact = s.events.get("contact", s.events.get("contact_detected"))
    side = working & (s.t_s >= (t_contact - 1.0 if t_contact is not None else s.t_s[0]))
    ax.plot(s.tip_m[side, 0] * 1e3, s.tip_m[side, 2] * um, color="tab:red", lw=1.2, label="tip")
    for kind, marker in (("contact", "o"), ("puncture", "X"), ("contact_detected", "s"),
                         ("puncture_detected", "D")):
        if kind in s.events:
            i = int(np.argmin(np.abs(s.t_s - s.events[kind])))
            color, label = _EVENT_STYLE[kind]
            ax.plot(s.tip_m[i, 0] * 1e3, s.tip_m[i, 2] * um, marker, color=color, mfc="none"
                    if kind.endswith("_detected") else color, label=label)
    ax.set(xlabel="x (mm)", ylabel="z (µm)", title="Insertion, side view")
    if side.any():
        plain_ticks(ax, x_min_span=0.01, y_min_span=5.0)  # 10 µm of x, 5 µm of z at least
    else:
        _note(ax, "no lowering or insertion:\nthe trial ended before it lowered the needle")
    _legend(ax, fontsize=7)
    # (d) extra Z travel after contact and after puncture
    ax = fig.add_subplot(grid[0, 3])
    for kind, color in (("contact", "tab:orange"), ("puncture", "tab:red")):
        extra = s.extra_z_um(kind, until_s=float(s.t_s[working][-1]) if working.any() else None)
        if extra is not None:
            ax.plot(extra[0], extra[1], color=color, label=f"after true {kind}")
            detected = s.events.get(f"{kind}_detected")
            over = s.overshoot_um(kind)
            if detected is not None and over is not None:
                ax.plot(detected - s.events[kind], over, "o", color=color,
                        label=f"{kind} detected: {over:.1f} µm")
    ax.axhline(0, color="k", lw=0.5)
    ax.set(xlabel="time after event (s)", ylabel="extra z travel (µm)",
           title="Extra Z travel after events\n(until retraction)")
    plain_ticks(ax)
    if "contact" not in s.events:
        _note(ax, _no_contact_note(s))
    _legend(ax, fontsize=7)
    # (e) error to goal over time
    ax = fig.add_subplot(grid[1, 0:2])
    err = s.error_to_goal_um()
    if err is not None:
        ax.semilogy(s.t_s, np.maximum(err, 0.1), color="tab:blue")
    else:
        _note(ax, "no goal in the recording: the trial ended before one was set")
    _mark_events(ax, s, ("navigated", "contact", "contact_detected", "puncture", "puncture_detected",
                        "double_puncture", "tissue_damage", "estop", "estop_released"))
    _abort_span(ax, s)
    ax.set(xlabel="time (s)", ylabel="XY error to goal (µm)", title="Error to goal")
    _legend(ax, fontsize=7)
    # (f) tip speed during navigation and insertion
    ax = fig.add_subplot(grid[1, 2:4])
    speed = s.speed_mm_s()
    for name, color in colors.items():
        mask = labels == name
        ax.plot(s.t_s[mask], speed[mask], ".", ms=2, color=color, label=name)
    _mark_events(ax, s, ("estop", "estop_released"))
    _abort_span(ax, s)
    ax.set(xlabel="time (s)", ylabel="tip speed (mm/s)", title="Tip speed by phase")
    plain_ticks(ax)
    _legend(ax, fontsize=7, markerscale=4)
    fig.suptitle(f"{s.name}: trial overview (tip from {s.source}); {_duration_text(s)}")
    return fig


def _no_contact_note(s: TrialSeries) -> str:
    """Why the extra-Z panel is empty: no simulator truth, or the trial ended before the true contact."""
    if s.source != "truth":
        return "no true contact to measure from:\nthe recording has no simulator truth"
    return "no true contact:\nthe trial ended before the needle\ntouched the retina"


def _duration_text(s: TrialSeries) -> str:
    """`duration 2.1 s (first state to the end of the tree) + abort policy 0.5 s`."""
    text = f"duration {s.duration_s:.1f} s (first state to the end of the tree)"
    if s.abort_duration_s is not None:
        text += f" + abort policy {s.abort_duration_s:.1f} s"
    return text


def scores_figure(s: TrialSeries, path: Path) -> Path:
    """Write NCC drop and p(puncture) over time, with the trial's thresholds and events, to `path` (PNG)."""
    fig = draw_scores(s)
    fig.savefig(path)  # at the figure's own dpi: the layout was computed for it
    plt.close(fig)
    return path


def draw_scores(s: TrialSeries) -> Figure:
    """NCC drop and p(puncture) over time with `s.ncc_gamma` and `s.puncture_threshold`, each labelled with
    where its value came from (the caller closes the figure)."""
    gamma, threshold = s.ncc_gamma, s.puncture_threshold
    fig, (a, b) = plt.subplots(2, 1, figsize=(12, 6), dpi=110, sharex=True, constrained_layout=True)
    a.plot(s.scores_t_s, s.ncc_drop, color="tab:orange", label="NCC drop")
    a.axhline(gamma.value, color="k", ls=":", label=f"γ = {gamma.value:g} ({gamma.note})")
    _mark_events(a, s, ("contact", "contact_detected", "estop"))
    a.set(ylabel="NCC drop", title="Contact detector (paper eqs. 1–2)")
    plain_ticks(a)
    _legend(a, fontsize=7)
    b.plot(s.scores_t_s, s.p_puncture, color="tab:red", label="p(puncture)")
    b.axhline(threshold.value, color="k", ls=":", label=f"threshold {threshold.value:g} ({threshold.note})")
    _mark_events(b, s, ("puncture", "puncture_detected", "double_puncture", "estop"))
    b.set(xlabel="time (s)", ylabel="p(puncture)", ylim=(-0.05, 1.05), title="Puncture CNN")
    _legend(b, fontsize=7)
    fig.suptitle(f"{s.name}: detector scores")
    return fig
