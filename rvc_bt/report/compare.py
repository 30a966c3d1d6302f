"""Side-by-side statistics of several recorded trials: a figure and the numbers behind it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from rvc_bt.report.series import TrialSeries
from rvc_bt.stats import summarize


def trial_numbers(s: TrialSeries) -> dict[str, Any]:
    """The per-trial numbers of the comparison, from the trajectory (same definitions as run_summary)."""
    err = s.error_to_goal_um()
    t_landed = s.events.get("contact", s.events.get("navigated_detected"))
    xy = None
    if err is not None and t_landed is not None:
        xy = float(err[int(np.argmin(np.abs(s.t_s - t_landed)))])
    return {"name": s.name, "xy_error_um": xy, "contact_overshoot_um": s.overshoot_um("contact"),
            "puncture_overshoot_um": s.overshoot_um("puncture"), "duration_s": float(s.t_s[-1] - s.t_s[0]),
            "double_puncture": "double_puncture" in s.events, "tissue_damage": "tissue_damage" in s.events,
            "status": s.metrics.get("status")}


def comparison(series: list[TrialSeries], path: Path) -> dict[str, Any]:
    """Write box plots of the per-trial numbers and overlaid XY trajectories; return the statistics."""
    rows = [trial_numbers(s) for s in series]
    keys = ("xy_error_um", "contact_overshoot_um", "puncture_overshoot_um", "duration_s")
    stats: dict[str, Any] = {k: summarize([r[k] for r in rows if r[k] is not None]) for k in keys}
    stats["trials"] = len(rows)
    stats["double_punctures"] = sum(r["double_puncture"] for r in rows)
    stats["tissue_damage"] = sum(r["tissue_damage"] for r in rows)
    fig, axes = plt.subplots(1, 5, figsize=(20, 4.5), constrained_layout=True)
    titles = ("XY error at contact (µm)", "contact overshoot (µm)", "puncture overshoot (µm)", "duration (s)")
    for ax, key, title in zip(axes[:4], keys, titles, strict=True):
        values = [r[key] for r in rows if r[key] is not None]
        if values:
            ax.boxplot(values, widths=0.5)
            ax.plot(np.ones(len(values)) + np.linspace(-0.1, 0.1, len(values)), values, "o", ms=4, alpha=0.7)
        ax.set(title=title, xticks=[])
    ax = axes[4]
    for s in series:
        rel = s.tip_m[:, :2] - (np.array(s.goal_m) if s.goal_m is not None else s.tip_m[-1, :2])
        nav = s.navigation()
        ax.plot(rel[nav, 0] * 1e3, rel[nav, 1] * 1e3, lw=1, label=s.name)
    ax.plot(0, 0, "*", color="tab:green", ms=14)
    ax.set(title="navigation relative to goal", xlabel="x (mm)", ylabel="y (mm)")
    ax.set_aspect("equal", adjustable="datalim")
    if len(series) <= 10:
        ax.legend(fontsize=6)
    fig.suptitle(f"{len(series)} trials: double punctures {stats['double_punctures']}, "
                 f"tissue damage {stats['tissue_damage']}")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {"stats": stats, "trials": rows}
