"""Side-by-side statistics of several recorded trials: a figure and the numbers behind it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from rvc_bt.report.figures import plain_ticks
from rvc_bt.report.series import TrialSeries
from rvc_bt.stats import summarize

KEYS = ("xy_error_um", "contact_overshoot_um", "puncture_overshoot_um", "duration_s")
_TITLES = ("XY error at contact (µm)", "contact overshoot (µm)", "puncture overshoot (µm)",
           "duration (s): first state to\nthe end of the tree (no abort policy)")
_MIN_SPAN = (1.0, 1.0, 1.0, 0.2)  # the narrowest y range a box is drawn in (its unit): a 1e-9 µm spread is flat


def trial_numbers(s: TrialSeries) -> dict[str, Any]:
    """The per-trial numbers of the comparison, from the trajectory (same definitions as run_summary)."""
    err = s.error_to_goal_um()
    t_landed = s.events.get("contact", s.events.get("navigated_detected"))
    xy = None
    if err is not None and t_landed is not None:
        xy = float(err[int(np.argmin(np.abs(s.t_s - t_landed)))])
    return {"name": s.name, "variant": s.variant, "seed": s.seed, "trial_id": s.trial_id, "complete": s.complete,
            "xy_error_um": xy, "contact_overshoot_um": s.overshoot_um("contact"),
            "puncture_overshoot_um": s.overshoot_um("puncture"),
            # a recording cut short (still written, or a crash) gives only a lower bound: not a duration
            "duration_s": s.duration_s if s.complete else None,
            "duration_source": s.duration_source if s.complete else "cut short", "abort_policy_s": s.abort_duration_s,
            "double_puncture": "double_puncture" in s.events, "tissue_damage": "tissue_damage" in s.events,
            "status": s.metrics.get("status")}


def comparison(series: list[TrialSeries], path: Path) -> dict[str, Any]:
    """Write box plots of the per-trial numbers and overlaid XY trajectories; return the statistics."""
    rows = [trial_numbers(s) for s in series]
    labels = list(dict.fromkeys(r["variant"] for r in rows))  # in the order given
    variants = [{"variant": label, "seeds": [r["seed"] for r in rows if r["variant"] == label],
                 "stats": comparison_stats([r for r in rows if r["variant"] == label])} for label in labels]
    stats = comparison_stats(rows)
    fig = draw_comparison(series, rows, stats, variants)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {"stats": stats, "variants": variants, "trials": rows, "notes": variant_notes(variants)}


def variant_notes(variants: list[dict[str, Any]]) -> list[str]:
    """What a reader of a comparison of several variants must know: seeds that do not pair up."""
    if len(variants) < 2:
        return []
    first = variants[0]
    notes = []
    for other in variants[1:]:
        if set(map(str, other["seeds"])) != set(map(str, first["seeds"])):
            notes.append(f"the variants ran different eyes: {first['variant']!r} seeds {first['seeds']}, "
                         f"{other['variant']!r} seeds {other['seeds']} (compare like seeds for a paired result)")
    return notes


def comparison_stats(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Statistics of the per-trial numbers (the abort policy's time apart from the duration), and counts."""
    stats: dict[str, Any] = {k: summarize([r[k] for r in rows if r[k] is not None]) for k in KEYS}
    stats["abort_policy_s"] = summarize([r["abort_policy_s"] for r in rows if r["abort_policy_s"] is not None])
    stats["trials"] = len(rows)
    stats["double_punctures"] = sum(r["double_puncture"] for r in rows)
    stats["tissue_damage"] = sum(r["tissue_damage"] for r in rows)
    return stats


def draw_comparison(series: list[TrialSeries], rows: list[dict[str, Any]], stats: dict[str, Any],
                    variants: list[dict[str, Any]] | None = None) -> Figure:
    """The comparison figure (the caller closes it): a box per number (one per variant, side by side), and
    the navigations overlaid."""
    labels = [v["variant"] for v in variants] if variants else [""]
    fig, axes = plt.subplots(1, 5, figsize=(20 + 2 * max(len(labels) - 1, 0), 4.5), constrained_layout=True)
    for ax, key, title, span in zip(axes[:4], KEYS, _TITLES, _MIN_SPAN, strict=True):
        if len(labels) > 1:
            groups = [[r[key] for r in rows if r["variant"] == label and r[key] is not None] for label in labels]
            _boxes(ax, groups, span)
            ax.set_xticks(range(1, len(labels) + 1), [f"{label}\nn = {len(g)}" for label, g in
                                                       zip(labels, groups, strict=True)], fontsize=7)
            ax.set(title=title)
            continue
        values = [r[key] for r in rows if r[key] is not None]
        _box(ax, values, span)
        ax.set(title=title, xticks=[], xlabel=f"n = {len(values)} of {len(rows)} trials")
    ax = axes[4]
    for s in series:
        rel = s.tip_m[:, :2] - (np.array(s.goal_m) if s.goal_m is not None else s.tip_m[-1, :2])
        nav = s.navigation()
        ax.plot(rel[nav, 0] * 1e3, rel[nav, 1] * 1e3, lw=1, label=s.name)
    ax.plot(0, 0, "*", color="tab:green", ms=14)
    ax.set(title="navigation relative to goal", xlabel="x (mm)", ylabel="y (mm)")
    plain_ticks(ax)
    ax.set_aspect("equal", adjustable="datalim")
    if len(series) <= 10:
        ax.legend(fontsize=6)
    head = f"{len(series)} trials" if len(labels) <= 1 else f"{len(series)} trials of {len(labels)} variants"
    fig.suptitle(f"{head}: double punctures {stats['double_punctures']}, tissue damage {stats['tissue_damage']}")
    return fig


def _boxes(ax: plt.Axes, groups: list[list[float]], min_span: float) -> None:
    """Side-by-side boxes, one per variant, with their points; an empty variant shows no box."""
    drawn = [(i + 1, g) for i, g in enumerate(groups) if g]
    if not drawn:
        ax.text(0.5, 0.5, "no trial got this far", transform=ax.transAxes, ha="center", va="center",
                fontsize=9, color="0.35")
        return
    ax.boxplot([g for _, g in drawn], positions=[p for p, _ in drawn], widths=0.5)
    for position, values in drawn:
        ax.plot(position + np.linspace(-0.1, 0.1, len(values)), values, "o", ms=4, alpha=0.7)
    plain_ticks(ax, y_min_span=min_span)


def _box(ax: plt.Axes, values: list[float], min_span: float) -> None:
    """A box plot with the points beside it, in plain ticks at least `min_span` tall; a note when empty."""
    if not values:
        ax.text(0.5, 0.5, "no trial got this far", transform=ax.transAxes, ha="center", va="center",
                fontsize=9, color="0.35")
        return
    ax.boxplot(values, widths=0.5)
    ax.plot(np.ones(len(values)) + np.linspace(-0.1, 0.1, len(values)), values, "o", ms=4, alpha=0.7)
    plain_ticks(ax, y_min_span=min_span)
