"""`build_report(recordings, out_dir)`: every figure for every recording, plus a comparison for several."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rvc_bt.recording.reader import read_recording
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
    duplicates: list[str] = []
    seen: dict[object, Path] = {}
    for path in recordings:
        key = path.resolve()
        if key in seen:  # the same file given twice would count its trial twice
            duplicates.append(str(path))
            continue
        rec = read_recording(path)
        trial = rec.meta.get("trial_id")
        if trial and ("trial", trial) in seen:  # a copy of a recording already read: one trial
            duplicates.append(str(path))
            continue
        seen[key] = path
        if trial:
            seen[("trial", trial)] = path
        if not rec.complete:
            incomplete.append(str(path))
        s = trial_series(rec, name=_unique(path.stem, [x.name for x in series]))
        series.append(s)
        files.append(str(trial_figure(s, out_dir / f"{s.name}_trial.png")))
        files.append(str(scores_figure(s, out_dir / f"{s.name}_scores.png")))
    summary: dict[str, Any] = {"recordings": [str(p) for p in recordings], "incomplete": incomplete,
                               "duplicates": duplicates}
    if len(series) >= 2:
        summary.update(comparison(series, out_dir / "comparison.png"))
        files.append(str(out_dir / "comparison.png"))
    else:
        summary["trials"] = [trial_numbers(s) for s in series]
        summary["notes"] = []
    summary["files"] = files
    write_summary("--out", out_dir / "summary.json", summary)
    return summary


def _unique(name: str, taken: list[str]) -> str:
    out, i = name, 1
    while out in taken:
        i += 1
        out = f"{name}_{i}"
    return out
