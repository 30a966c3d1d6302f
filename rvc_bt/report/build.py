"""`build_report(recordings, out_dir)`: every figure for every recording, plus a comparison for several."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rvc_bt.errors import UsageError
from rvc_bt.recording.reader import Recording, read_recording
from rvc_bt.report.compare import comparison, trial_numbers
from rvc_bt.report.figures import scores_figure, trial_figure
from rvc_bt.report.series import TrialSeries, trial_series
from rvc_bt.summary_file import write_summary


def build_report(recordings: list[Path], out_dir: Path) -> dict[str, Any]:
    """Write `<name>_trial.png`, `<name>_scores.png` per recording and, for two or more, `comparison.png`
    and `summary.json` into `out_dir`; return the summary (blocks; about a second per recording)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    series: list[TrialSeries] = []
    files: list[str] = []
    incomplete: list[str] = []
    shortfalls: dict[str, str] = {}
    duplicates: list[str] = []
    for path, rec in _one_copy_per_trial(recordings, duplicates):
        if not rec.complete:
            incomplete.append(str(path))
            shortfalls[str(path)] = rec.shortfall
        try:
            s = trial_series(rec, name=_unique(path.stem, [x.name for x in series]))
        except (KeyError, TypeError, ValueError, IndexError) as exc:  # an rvc-bt file, but not as this version writes
            raise UsageError(f"recording {str(path)!r}: a message does not have the fields this version of "
                             f"rvc-bt reads ({type(exc).__name__}: {exc})") from exc
        series.append(s)
        files.append(str(trial_figure(s, out_dir / f"{s.name}_trial.png")))
        files.append(str(scores_figure(s, out_dir / f"{s.name}_scores.png")))
    summary: dict[str, Any] = {"recordings": [str(p) for p in recordings], "incomplete": incomplete,
                               "shortfalls": shortfalls, "duplicates": duplicates}
    if len(series) >= 2:
        summary.update(comparison(series, out_dir / "comparison.png"))
        files.append(str(out_dir / "comparison.png"))
    else:
        summary["trials"] = [trial_numbers(s) for s in series]
        summary["notes"] = []
    summary["files"] = files
    write_summary("--out", out_dir / "summary.json", summary)
    return summary


def _one_copy_per_trial(recordings: list[Path], duplicates: list[str]) -> list[tuple[Path, Recording]]:
    """Each trial once, in the order given: of the copies of one trial (the same file, or files with the same
    trial id) the complete one, else the longest, is kept; the others go to `duplicates`."""
    kept: dict[object, tuple[Path, Recording]] = {}
    for path in recordings:
        key: object = path.resolve()
        if key in kept:  # the same file given twice would count its trial twice
            duplicates.append(str(path))
            continue
        rec = read_recording(path)
        trial = rec.meta.get("trial_id")
        if trial:
            key = ("trial", trial)
        if key in kept:
            held_path, held = kept[key]
            if (rec.complete, rec.duration_s) > (held.complete, held.duration_s):
                duplicates.append(str(held_path))
                kept[key] = (path, rec)  # replaces the shorter copy, in its place in the order
            else:
                duplicates.append(str(path))
            continue
        kept[key] = (path, rec)
    return list(kept.values())


def _unique(name: str, taken: list[str]) -> str:
    out, i = name, 1
    while out in taken:
        i += 1
        out = f"{name}_{i}"
    return out
