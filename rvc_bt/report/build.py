"""`build_report(recordings, out_dir)`: every figure for every recording, plus a comparison for several."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from rvc_bt.errors import UsageError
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
    shortfalls: dict[str, str] = {}
    duplicates: list[str] = []
    for copy in _one_copy_per_trial(recordings, duplicates):
        if not copy.complete:
            incomplete.append(str(copy.path))
            shortfalls[str(copy.path)] = copy.shortfall
        if copy.series is None:
            assert copy.problem is not None
            raise copy.problem
        s = dataclasses.replace(copy.series, name=_unique(copy.path.stem, [x.name for x in series]))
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


@dataclasses.dataclass(frozen=True)
class _Copy:
    """What the report keeps of one recording: its series, not the recording (frames and all)."""

    path: Path
    complete: bool
    shortfall: str
    duration_s: float
    series: TrialSeries | None  # None: nothing to plot (`problem` says why; raised if this copy is kept)
    problem: UsageError | None = None

    @property
    def rank(self) -> tuple[bool, bool, float]:
        """Which copy of a trial the report keeps: the one with a series, complete, then the longest."""
        return self.series is not None, self.complete, self.duration_s


def _read_copy(path: Path) -> tuple[object, _Copy]:
    """The recording's trial key (its trial id, else the file) and its `_Copy`."""
    rec = read_recording(path)
    s: TrialSeries | None = None
    problem: UsageError | None = None
    try:
        s = trial_series(rec, name=path.stem)
    except UsageError as exc:  # no trajectory: a problem only if no better copy of the trial comes
        problem = exc
    except (KeyError, TypeError, ValueError, IndexError) as exc:  # an rvc-bt file, but not as this version writes
        raise UsageError(f"recording {str(path)!r}: a message does not have the fields this version of "
                         f"rvc-bt reads ({type(exc).__name__}: {exc})") from exc
    trial = rec.meta.get("trial_id")
    return (("trial", trial) if trial else path.resolve()), _Copy(path, rec.complete, rec.shortfall,
                                                                  rec.duration_s, s, problem)


def _one_copy_per_trial(recordings: list[Path], duplicates: list[str]) -> list[_Copy]:
    """Each trial once, in the order given: of the copies of one trial (the same file, or files with the same
    trial id) the complete one, else the longest, is kept; the others go to `duplicates`. One recording is
    held at a time: only its series is kept."""
    kept: dict[object, _Copy] = {}
    read: set[Path] = set()
    for path in recordings:
        if path.resolve() in read:  # the same file given twice would count its trial twice
            duplicates.append(str(path))
            continue
        read.add(path.resolve())
        key, copy = _read_copy(path)
        held = kept.get(key)
        if held is None:
            kept[key] = copy
        elif copy.rank > held.rank:
            duplicates.append(str(held.path))
            kept[key] = copy  # replaces the shorter copy, in its place in the order
        else:
            duplicates.append(str(path))
    return list(kept.values())


def _unique(name: str, taken: list[str]) -> str:
    out, i = name, 1
    while out in taken:
        i += 1
        out = f"{name}_{i}"
    return out
