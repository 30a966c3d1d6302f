"""The report on trials that did not run to the end: the duration is the run's (the abort policy apart),
phases between and after skills and the abort policy's are told apart, axes never use offset notation, and
an empty panel says why. On small recordings built here, so each clause is checked exactly."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure

from rvc_bt.recording import Recording
from rvc_bt.report.compare import comparison_stats, draw_comparison, trial_numbers
from rvc_bt.report.figures import draw_trial
from rvc_bt.report.series import (
    ABORT_SUFFIX,
    AFTER_ABORT,
    AFTER_TREE,
    BEFORE,
    BETWEEN,
    TrialSeries,
    trial_series,
)

DT_S = 1 / 60
# (from, tree, running skill, root status): the main tree navigates, lowers, pauses between two skills, holds,
# fails at 2.0 s (e.g. an e-stop); the abort policy then retracts until 2.5 s.
TIMELINE = ((0.0, "main", "navigate", "RUNNING"), (1.0, "main", "lower", "RUNNING"),
            (1.5, "main", "", "RUNNING"), (1.6, "main", "infuse", "RUNNING"), (2.0, "main", "", "FAILURE"),
            (2.05, "abort", "abort_retract", "RUNNING"), (2.5, "abort", "", "SUCCESS"))
END_S = 2.8


def _snapshot(stamp_s: float, tree: str, skill: str, root_status: str) -> dict[str, Any]:
    nodes = [{"name": "abort" if tree == "abort" else "cannulation", "kind": "sequence", "status": root_status}]
    if skill:
        nodes.append({"name": skill, "kind": "skill", "status": "RUNNING"})
    return {"stamp_s": stamp_s, "phase": tree, "nodes": nodes, "entries": {}}


def _tip_m(t_s: float, x_spread_m: float, lower_speed_m_s: float) -> list[float]:
    """Navigate in x, then lower in z with x fixed to within `x_spread_m` (the side view's x range)."""
    if t_s < 1.0:
        return [-0.5e-3 + 0.3e-3 * t_s, 0.0, 0.4e-3]
    return [-0.2e-3 + x_spread_m * (t_s - 1.0), 0.0, 0.4e-3 - lower_speed_m_s * min(t_s - 1.0, 1.0)]


def _recording(name: str, *, run_duration_s: float | None = 2.0, contact: bool = True,
               lower_speed_m_s: float = 0.1e-3, x_spread_m: float = 1e-9) -> Recording:
    """A recording of TIMELINE: robot states with the kinematic tip, snapshots, events, the trial end."""
    stamps = np.arange(0.0, END_S + 1e-9, DT_S)
    states = [(t, {"tick": i + 1, "seq": i, "stamp_s": float(t), "q": [0.0], "dq": [0.0], "mode": "ok",
                   "tip_m": _tip_m(float(t), x_spread_m, lower_speed_m_s)}) for i, t in enumerate(stamps)]
    snaps = [(t, _snapshot(t, tree, skill, status)) for t, tree, skill, status in TIMELINE]
    events = []
    if contact:  # true contact at 1.2 s, detected 3 samples later: a 5 µm overshoot at 0.1 mm/s
        detected_s = 1.2 + 3 * DT_S
        events += [(1.2, {"stamp_s": 1.2, "type": "contact", "source": "sim", "detail": {}}),
                   (detected_s, {"stamp_s": detected_s, "type": "contact", "source": "executive", "detail": {}})]
    detail = {"status": "failure"} | ({} if run_duration_s is None else {"duration_s": run_duration_s})
    events.append((END_S, {"stamp_s": END_S, "type": "trial_end", "source": "executive", "detail": detail}))
    topics = {"/rvc/robot/state": states, "/rvc/bt/snapshot": snaps, "/rvc/events": events}
    return Recording(path=Path(f"{name}.mcap"), complete=True, meta={"px_per_mm": 136.33, "goal_px": [100.0, 240.0]},
                     topics=topics)


def _label_at(s: TrialSeries, t_s: float) -> str:
    return s.phase_label[int(np.argmin(np.abs(s.t_s - t_s)))]


def test_the_duration_is_the_run_s_and_the_abort_policy_is_apart() -> None:
    s = trial_series(_recording("a"))
    assert (s.duration_s, s.duration_source) == (2.0, "run summary")
    assert s.abort_duration_s == pytest.approx(END_S - 2.05)
    row = trial_numbers(s)
    assert row["duration_s"] == 2.0 and row["abort_policy_s"] == pytest.approx(END_S - 2.05)


def test_without_the_run_s_duration_it_ends_before_the_abort_policy() -> None:
    s = trial_series(_recording("a", run_duration_s=None))
    assert s.duration_source == "recording"
    assert s.duration_s == pytest.approx(2.05 - DT_S, abs=1e-9)  # the last state before the abort policy


@pytest.mark.parametrize(("t_s", "label"), [
    (0.5, "navigate"), (1.55, BETWEEN), (1.8, "infuse"), (2.02, AFTER_TREE), (2.3, "abort_retract" + ABORT_SUFFIX),
    (2.7, AFTER_ABORT),
], ids=["skill", "between-skills", "next-skill", "after-the-tree", "abort-skill", "after-the-abort-policy"])
def test_every_sample_is_labelled_with_what_was_going_on(t_s: float, label: str) -> None:
    assert _label_at(trial_series(_recording("a")), t_s) == label


def test_samples_before_the_first_snapshot_are_before_the_first_skill() -> None:
    rec = _recording("a")
    rec.topics["/rvc/bt/snapshot"] = [(t, m) for t, m in rec.topics["/rvc/bt/snapshot"] if t >= 1.0]
    s = trial_series(rec)
    assert _label_at(s, 0.5) == BEFORE and BEFORE not in s.phase_label[int(1.1 / DT_S):]


def _phase_legend(fig: Figure) -> dict[str, tuple[float, ...]]:
    """Legend label → colour of the tip-speed panel (the last axes)."""
    ax = fig.axes[-1]
    return {line.get_label(): to_rgba(line.get_color()) for line in ax.get_lines()}


def test_the_abort_policy_has_its_own_colour_and_legend_label() -> None:
    fig = draw_trial(trial_series(_recording("a")))
    try:
        colors = _phase_legend(fig)
        abort = colors["abort_retract" + ABORT_SUFFIX]
        assert abort not in [c for label, c in colors.items() if label != "abort_retract" + ABORT_SUFFIX]
        assert {BETWEEN, AFTER_TREE, AFTER_ABORT} <= set(colors) and "before" not in colors
        assert len(set(colors.values())) == len(colors)  # no two phases share a colour
    finally:
        plt.close(fig)


def _offsets(fig: Figure) -> list[str]:
    """Every axis's offset text ("1e-6+5.6098e-1"), drawn."""
    fig.canvas.draw()
    return [t for ax in fig.axes for axis in (ax.xaxis, ax.yaxis) if (t := axis.get_offset_text().get_text())]


def test_a_tiny_x_spread_in_the_side_view_is_plain_and_not_blown_up() -> None:
    fig = draw_trial(trial_series(_recording("a", x_spread_m=1e-9)))
    try:
        assert _offsets(fig) == []
        side = next(ax for ax in fig.axes if ax.get_title() == "Insertion, side view")
        low, high = side.get_xlim()
        assert high - low >= 0.01 - 1e-12  # mm: at least 10 µm wide
    finally:
        plt.close(fig)


def test_comparison_boxes_of_an_almost_equal_number_are_plain_and_flat() -> None:
    series = [trial_series(_recording("a")), trial_series(_recording("b", lower_speed_m_s=0.1e-3 * (1 + 1e-9)))]
    rows = [trial_numbers(s) for s in series]
    a, b = rows[0]["contact_overshoot_um"], rows[1]["contact_overshoot_um"]
    assert a != b and a == pytest.approx(5.0) and b == pytest.approx(5.0)  # a 1e-9 µm spread
    fig = draw_comparison(series, rows, comparison_stats(rows))
    try:
        assert _offsets(fig) == []
        box = next(ax for ax in fig.axes if ax.get_title() == "contact overshoot (µm)")
        low, high = box.get_ylim()
        assert high - low >= 1.0 - 1e-9 and low < 5.0 < high
    finally:
        plt.close(fig)


def _texts(ax: plt.Axes) -> str:
    return " ".join(t.get_text() for t in ax.texts)


def test_an_empty_extra_z_panel_says_why() -> None:
    fig = draw_trial(trial_series(_recording("a", contact=False)))
    try:
        extra = next(ax for ax in fig.axes if ax.get_title().startswith("Extra Z travel"))
        assert "no true contact" in _texts(extra)
    finally:
        plt.close(fig)
    fig = draw_trial(trial_series(_recording("a")))
    try:
        extra = next(ax for ax in fig.axes if ax.get_title().startswith("Extra Z travel"))
        assert _texts(extra) == ""
    finally:
        plt.close(fig)


def test_the_figure_title_says_which_duration_it_shows() -> None:
    fig = draw_trial(trial_series(_recording("a")))
    try:
        title = fig.get_suptitle()
        assert "duration 2.0 s (first state to the end of the tree)" in title and "abort policy 0.8 s" in title
    finally:
        plt.close(fig)


def test_the_trial_s_last_snapshot_ends_the_tree_even_with_a_skill_shown_running() -> None:
    """An interrupted tree's last snapshot (`ended`) shows it as it was halted: the samples after it are
    after the tree, and the tree's duration ends there."""
    rec = _recording("a", run_duration_s=None)
    last = _snapshot(1.8, "main", "infuse", "RUNNING") | {"ended": {"status": "interrupted", "reason": "SIGINT"}}
    rec.topics["/rvc/bt/snapshot"] = [(t, m) for t, m in rec.topics["/rvc/bt/snapshot"] if t < 1.8] + [(1.8, last)]
    s = trial_series(rec)
    assert _label_at(s, 1.7) == "infuse" and _label_at(s, 2.5) == AFTER_TREE
    assert s.duration_s == pytest.approx(1.8) and s.abort_duration_s is None
