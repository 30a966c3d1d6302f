"""`rvc-bt report` and `rvc-bt replay --at` on a real recorded cannulation (the recorder attached to the
executive as `run_trial`'s attach hook will do it), and the figures' numbers against the run summary."""

from __future__ import annotations

import copy
import dataclasses
import json
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import cv2
import matplotlib.pyplot as plt
import pytest
from matplotlib.figure import Figure
from matplotlib.transforms import Bbox

from rvc_bt.perception.contact_ncc import NccSettings
from rvc_bt.puncture.detector import ConfirmationRule
from rvc_bt.recording import Recording, read_recording
from rvc_bt.report.compare import variant_notes
from rvc_bt.report.figures import draw_scores, draw_trial
from rvc_bt.report.series import AFTER_TREE, Threshold, TrialSeries, trial_series

ROOT = Path(__file__).resolve().parents[1]

# One recorded trial through run_trial's attach hook (what `rvc-bt run --record` does).
RECORD = r"""
import json, sys
from pathlib import Path
import rvc_bt.executive.session as session
from rvc_bt.recording.attach import RecordingAttachment
from rvc_bt.tree.load import load_tree
tree, seed, out = sys.argv[1], int(sys.argv[2]), Path(sys.argv[3])
attach = RecordingAttachment(out, {"seed": seed, "tree": tree})
res = session.run_trial(session.TrialOptions(tree=load_tree(Path(tree), []), seed=seed, attach=attach))
attach.close({"status": res.outcome.status, "duration_s": res.outcome.duration_s, **res.metrics})
print(json.dumps({**res.metrics, "duration_s": res.outcome.duration_s}))
"""


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("rec") / "seed5.mcap"
    proc = subprocess.run([sys.executable, "-c", RECORD, "trees/cannulation.yaml", "5", str(path)], cwd=ROOT,
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return path, json.loads(proc.stdout.strip().splitlines()[-1])


def _record(factory: pytest.TempPathFactory, tree: str, seed: int, name: str) -> Path:
    """Record one trial of `tree` on eye `seed` to a fresh folder (the RECORD script); its path."""
    path = factory.mktemp("rec") / name
    proc = subprocess.run([sys.executable, "-c", RECORD, tree, str(seed), str(path)], cwd=ROOT,
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return path


@pytest.fixture(scope="module")
def recorded_again(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same trial run again (another trial id, the same numbers: lockstep is deterministic)."""
    return _record(tmp_path_factory, "trees/cannulation.yaml", 5, "again.mcap")


@pytest.fixture(scope="module")
def navigated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Another protocol on the same eye: navigation only."""
    return _record(tmp_path_factory, "trees/navigate_only.yaml", 5, "nav5.mcap")


def test_report_numbers_match_the_run_summary(recorded: tuple[Path, dict]) -> None:
    path, metrics = recorded
    s = trial_series(read_recording(path))
    assert s.source == "truth" and s.goal_px is not None
    assert {"contact", "contact_detected", "navigated_detected"} <= set(s.events)
    if metrics["contact_overshoot_um"] is not None:
        assert s.overshoot_um("contact") == pytest.approx(metrics["contact_overshoot_um"], abs=1e-6)
    if metrics["puncture_overshoot_um"] is not None:
        assert s.overshoot_um("puncture") == pytest.approx(metrics["puncture_overshoot_um"], abs=1e-6)
    phases = set(s.phase)
    assert {"navigate", "lower"} <= phases
    assert (s.duration_s, s.duration_source) == (metrics["duration_s"], "run summary")


def test_report_duration_without_the_run_summary_is_the_run_s_definition(recorded: tuple[Path, dict]) -> None:
    """From the first state to the end of the main tree, as run_trial measures it (not to the last truth)."""
    rec = read_recording(recorded[0])
    topics = copy.deepcopy(rec.topics)
    for _t, event in topics["/rvc/events"]:
        if event["type"] == "trial_end":
            event["detail"].pop("duration_s")
    s = trial_series(dataclasses.replace(rec, topics=topics))
    assert s.duration_source == "recording"
    assert s.duration_s == pytest.approx(recorded[1]["duration_s"], abs=1e-9)


def test_report_command_writes_figures_and_a_comparison(recorded: tuple[Path, dict], recorded_again: Path,
                                                        tmp_path: Path) -> None:
    path, metrics = recorded
    copy = recorded_again
    out = tmp_path / "report"
    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "report", str(path), str(copy), "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for name in ("seed5_trial.png", "seed5_scores.png", "again_trial.png", "comparison.png"):
        image = cv2.imread(str(out / name))
        assert image is not None and image.shape[0] > 300 and image.std() > 10, name
    summary = json.loads((out / "summary.json").read_text())
    assert summary["stats"]["trials"] == 2
    xy = summary["stats"]["xy_error_um"]
    assert xy["n"] == 2 and xy["median"] == pytest.approx(metrics["xy_error_um"], abs=1e-6)


def test_replay_prints_the_tree_at_a_time(recorded: tuple[Path, dict]) -> None:
    path, _ = recorded
    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "replay", str(path), "--at", "0.5", "--at", "60"],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    early, late = proc.stdout.split("--- t = 60.00 s ---")
    assert "* navigate [Navigate]" in early  # printed as `watch` prints a snapshot
    assert "✔ cannulation [Sequence]" in late or "✕ cannulation [Sequence]" in late
    assert "TRIAL ENDED: " in late  # the trial's last snapshot says how it ended


def test_report_of_a_missing_recording_is_bad_input(tmp_path: Path) -> None:
    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "report", str(tmp_path / "nope.mcap"), "--out",
                           str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "nope.mcap" in proc.stderr


@pytest.mark.parametrize(("flags", "words"), [
    (["--speed", "nan"], "--speed nan"),
    (["--speed", "0"], "--speed 0"),
    (["--step", "nan"], "--step nan"),
    (["--step", "1e-9"], "would print the tree"),
    (["--at", "nan"], "--at nan"),
], ids=["speed-nan", "speed-zero", "step-nan", "step-tiny", "at-nan"])
def test_replay_refuses_bad_times_and_speeds(recorded: tuple[Path, dict], flags: list[str], words: str) -> None:
    path, _ = recorded
    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "replay", str(path), *flags], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert words in proc.stderr and "Traceback" not in proc.stderr


def _with_entries(rec: Recording, change: Callable[[dict], None]) -> Recording:
    """A copy of `rec` whose tree entries (on /rvc/bt/entries and in the snapshots) went through `change`."""
    topics = copy.deepcopy(rec.topics)
    for topic in ("/rvc/bt/entries", "/rvc/bt/snapshot"):
        for _stamp, msg in topics.get(topic, []):
            if "entries" in msg:
                change(msg["entries"])
    return dataclasses.replace(rec, topics=topics)


def _legend_texts(fig: Figure) -> list[str]:
    return [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()]


def _scores_legend(s: TrialSeries) -> list[str]:
    """The legend texts of the scores figure of `s` (drawn and closed)."""
    fig = draw_scores(s)
    try:
        return _legend_texts(fig)
    finally:
        plt.close(fig)


def test_scores_draw_the_gamma_the_trial_used(recorded: tuple[Path, dict]) -> None:
    rec = read_recording(recorded[0])
    assert any(m["entries"].get("ncc_gamma") is not None for m in rec.series("/rvc/bt/entries"))
    s = trial_series(rec)
    assert s.ncc_gamma == Threshold(NccSettings().gamma, "recording")
    fig = draw_scores(s)
    try:
        assert f"γ = {NccSettings().gamma:g} (from the recording)" in _legend_texts(fig)
        assert fig.axes[0].lines[1].get_ydata()[0] == NccSettings().gamma
    finally:
        plt.close(fig)


def test_scores_draw_a_recorded_gamma_other_than_the_default(recorded: tuple[Path, dict]) -> None:
    rec = _with_entries(read_recording(recorded[0]),
                        lambda e: e.update(ncc_gamma=0.123) if "ncc_gamma" in e else None)
    s = trial_series(rec)
    assert s.ncc_gamma == Threshold(0.123, "recording")
    assert "γ = 0.123 (from the recording)" in _scores_legend(s)


def test_scores_draw_the_puncture_threshold_the_trial_used(recorded: tuple[Path, dict]) -> None:
    rec = read_recording(recorded[0])
    assert any(m["entries"].get("puncture_threshold") is not None for m in rec.series("/rvc/bt/entries"))
    assert trial_series(rec).puncture_threshold == Threshold(ConfirmationRule().threshold, "recording")
    other = _with_entries(rec, lambda e: e.update(puncture_threshold=0.7) if "puncture_threshold" in e else None)
    s = trial_series(other)
    assert s.puncture_threshold == Threshold(0.7, "recording")
    assert "threshold 0.7 (from the recording)" in _scores_legend(s)


def test_scores_fall_back_to_the_detector_defaults_and_say_so(recorded: tuple[Path, dict]) -> None:
    rec = _with_entries(read_recording(recorded[0]),
                        lambda e: (e.pop("ncc_gamma", None), e.pop("puncture_threshold", None)))
    s = trial_series(rec)
    assert s.ncc_gamma == Threshold(NccSettings().gamma, "detector default")
    assert s.puncture_threshold == Threshold(ConfirmationRule().threshold, "detector default")
    fig = draw_scores(s)
    try:
        texts = _legend_texts(fig)
        assert f"γ = {NccSettings().gamma:g} (detector default; not in the recording)" in texts
        assert f"threshold {ConfirmationRule().threshold:g} (detector default; not in the recording)" in texts
    finally:
        plt.close(fig)


def _titles_and_labels(fig: Figure) -> list[tuple[int, str, Bbox]]:
    """(panel, text, extent in pixels) of every panel's title and axis labels, the 3D z label included."""
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    out = []
    for i, ax in enumerate(fig.axes):
        texts = [ax.title, ax.xaxis.label, ax.yaxis.label] + ([ax.zaxis.label] if hasattr(ax, "zaxis") else [])
        out += [(i, t.get_text(), t.get_window_extent(renderer)) for t in texts if t.get_visible() and t.get_text()]
    return out


def test_trial_figure_titles_and_labels_fit_and_stay_apart(recorded: tuple[Path, dict]) -> None:
    fig = draw_trial(trial_series(read_recording(recorded[0])))
    try:
        texts = _titles_and_labels(fig)
        width, height = fig.bbox.width, fig.bbox.height
        cut = [text for _i, text, b in texts if b.x0 < 0 or b.y0 < 0 or b.x1 > width or b.y1 > height]
        assert not cut, f"cut off at the figure's edge: {cut}"
        gap_px = 3.0  # closer than this, labels of two panels read as one
        touching = [(a, b) for k, (i, a, box_a) in enumerate(texts) for j, b, box_b in texts[k + 1:]
                    if i != j and box_a.padded(gap_px).overlaps(box_b)]
        assert not touching, f"labels of different panels overlap: {touching}"
    finally:
        plt.close(fig)


def test_comparison_navigation_leaves_out_the_samples_after_the_tree(recorded: tuple[Path, dict]) -> None:
    s = trial_series(read_recording(recorded[0]))
    nav = s.navigation()
    last_nav = int(nav.nonzero()[0][-1])
    assert nav[: last_nav + 1].all() and not nav[last_nav + 1:].any()  # one stretch from the start
    assert {s.phase[i] for i in nav.nonzero()[0]} <= {"", "navigate"}
    assert s.phase[-1] == "" and not nav[-1]  # the tree had finished: no running skill, and not navigation
    assert s.phase_label[-1] == AFTER_TREE  # and the figures say so (not "before")


_NUMBER = r"(?:-?\d+\.\d µm|—)"


def test_report_prints_numbers_with_units(recorded: tuple[Path, dict], recorded_again: Path, tmp_path: Path) -> None:
    path, _ = recorded
    copy_path = recorded_again
    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "report", str(path), str(copy_path), "--out",
                           str(tmp_path / "report")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = proc.stdout.splitlines()
    row = next(line for line in lines if line.startswith("seed5: "))
    assert re.fullmatch(rf"seed5: XY error {_NUMBER}, contact overshoot {_NUMBER}, "
                        rf"puncture overshoot {_NUMBER}, duration \d+\.\d s", row), row
    stats = next(line for line in lines if line.strip().startswith("contact overshoot"))
    assert re.fullmatch(rf"\s+contact overshoot\s+median {_NUMBER}, mean {_NUMBER}, max {_NUMBER} \(n=2\)",
                        stats), stats
    assert not re.search(r"\d\.\d{3,}", proc.stdout), proc.stdout  # no raw floats


def test_report_of_a_cut_short_recording_prints_dashes_and_no_warnings(recorded: tuple[Path, dict],
                                                                       tmp_path: Path) -> None:
    data = recorded[0].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 10])  # still navigating: nothing to put in several legends
    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "report", str(cut), "--out", str(tmp_path / "r")],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "Warning" not in proc.stderr and "No artists" not in proc.stderr, proc.stderr[-2000:]
    # cut short: its duration is only a lower bound, so none is given
    assert re.search(r"^cut: XY error —, contact overshoot —, puncture overshoot —, duration —$",
                     proc.stdout, re.M), proc.stdout
    assert "cut short" in proc.stdout


def test_replay_refuses_a_negative_time(recorded: tuple[Path, dict]) -> None:
    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "replay", str(recorded[0]), "--at", "-1"],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "--at -1" in proc.stderr and "at or after 0" in proc.stderr and "Traceback" not in proc.stderr


def test_replay_past_the_end_says_it_shows_the_last_tree(recorded: tuple[Path, dict]) -> None:
    path, _ = recorded
    duration_s = read_recording(path).duration_s
    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "replay", str(path), "--at", "1", "--at", "1e6"],
                          cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr[-2000:]
    inside, past = proc.stdout.split("--- t = 1000000.00 s ---")
    note = f"(t is past the end of the recording, {duration_s:.1f} s: showing the last tree)"
    assert note in past and "past the end" not in inside
    assert "✔ cannulation [Sequence]" in past or "✕ cannulation [Sequence]" in past


def test_a_recording_given_twice_counts_once(recorded: tuple[Path, dict], tmp_path: Path) -> None:
    path, _ = recorded
    copy = tmp_path / "copy.mcap"  # the same trial under another name
    copy.write_bytes(path.read_bytes())
    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "report", str(path), str(path), str(copy), "--out",
                           str(tmp_path / "r")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert len(summary["trials"]) == 1 and summary["duplicates"] == [str(path), str(copy)]
    assert proc.stdout.count("is a recording already given (the same file or trial): counted once") == 2


def test_two_protocols_get_statistics_each(recorded: tuple[Path, dict], recorded_again: Path, navigated: Path,
                                           tmp_path: Path) -> None:
    path, metrics = recorded
    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "report", str(path), str(navigated), str(recorded_again),
                           "--out", str(tmp_path / "r")], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    by_name = {v["variant"]: v for v in summary["variants"]}
    assert set(by_name) == {"cannulation.yaml", "navigate_only.yaml"}
    assert by_name["cannulation.yaml"]["stats"]["trials"] == 2 and by_name["cannulation.yaml"]["seeds"] == [5, 5]
    assert by_name["navigate_only.yaml"]["stats"]["puncture_overshoot_um"]["n"] == 0
    assert by_name["cannulation.yaml"]["stats"]["xy_error_um"]["median"] == pytest.approx(metrics["xy_error_um"],
                                                                                           abs=1e-6)
    assert summary["notes"] == []  # the same eye (seed 5) in both: nothing to warn about
    assert variant_notes([{"variant": "a", "seeds": [1, 2]}, {"variant": "b", "seeds": [2, 3]}]) == [
        "the variants ran different eyes: 'a' seeds [1, 2], 'b' seeds [2, 3] (compare like seeds for a paired "
        "result)"]
    assert "variant cannulation.yaml (2 trials, seeds [5, 5]):" in proc.stdout
    assert all(row["seed"] == 5 and row["variant"] for row in summary["trials"])


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rvc_bt.cli", *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)


def test_a_recording_cut_inside_its_index_keeps_every_message(recorded: tuple[Path, dict], tmp_path: Path) -> None:
    data = recorded[0].read_bytes()
    whole = read_recording(recorded[0])
    for cut_bytes in (10, 7):  # inside the footer's CRC; after the footer, inside the closing magic
        cut = tmp_path / f"minus{cut_bytes}.mcap"
        cut.write_bytes(data[:-cut_bytes])
        rec = read_recording(cut)  # raised struct.error before
        assert rec.complete == (cut_bytes == 7) and not rec.corrupt  # the footer itself was read: all is there
        assert rec.count("/rvc/robot/state") == whole.count("/rvc/robot/state")
        proc = _cli("replay", str(cut), "--at", "1")
        assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
        assert ("was cut short" in proc.stdout) == (cut_bytes == 10)


def test_a_damaged_chunk_is_reported_as_corrupt(recorded: tuple[Path, dict], tmp_path: Path) -> None:
    data = bytearray(recorded[0].read_bytes())
    start = len(data) // 3
    data[start:start + 2000] = bytes(255 - b for b in data[start:start + 2000])
    damaged = tmp_path / "flip.mcap"
    damaged.write_bytes(bytes(data))
    rec = read_recording(damaged)  # read as complete and intact before
    # the chunk's checksum, or its decompressor first (where the bytes fall decides), finds the damage
    assert not rec.complete and rec.corrupt and rec.problem, rec.problem
    assert rec.count("/rvc/robot/state") < read_recording(recorded[0]).count("/rvc/robot/state")
    proc = _cli("report", str(damaged), "--out", str(tmp_path / "r"))
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "flip.mcap is corrupt (" in proc.stdout and "Traceback" not in proc.stderr


def test_the_complete_copy_of_a_trial_is_the_one_reported(recorded: tuple[Path, dict], tmp_path: Path) -> None:
    path = recorded[0]
    half = tmp_path / "half.mcap"
    half.write_bytes(path.read_bytes()[: path.stat().st_size // 2])  # the same trial id, cut short
    for order in ((half, path), (path, half)):
        out = tmp_path / f"r{order[0].stem}"
        proc = _cli("report", *map(str, order), "--out", str(out))
        assert proc.returncode == 0, proc.stderr[-2000:]
        summary = json.loads((out / "summary.json").read_text())
        assert summary["duplicates"] == [str(half)] and summary["incomplete"] == [], summary
        assert [row["duration_s"] for row in summary["trials"]] == [pytest.approx(recorded[1]["duration_s"],
                                                                                   abs=0.05)]


def test_a_folder_is_called_a_folder(tmp_path: Path) -> None:
    folder = tmp_path / "dir.mcap"
    folder.mkdir()
    for args in (("replay", str(folder), "--at", "1"), ("report", str(folder), "--out", str(tmp_path / "r"))):
        proc = _cli(*args)
        assert proc.returncode == 2, proc.stderr[-2000:]
        assert "folder" in proc.stderr and "no such" not in proc.stderr, proc.stderr
