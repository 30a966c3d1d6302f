"""`rvc-bt report RECORDING... --out DIR`: Fig. 3-style PNGs per trial, detector scores, side-by-side stats."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from rvc_bt.commands._arg_checks import writable_folder
from rvc_bt.errors import UsageError

NAME = "report"
HELP = "plots of recorded trials (paper Fig. 3 style) and statistics across several"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recordings", nargs="+", type=Path, help="trial recordings (.mcap)")
    parser.add_argument("--out", type=Path, required=True, help="folder for the PNGs and summary.json")


# What the console prints for each per-trial number: its label and unit (µm to 0.1 µm, as the figures do).
_NUMBERS = (("xy_error_um", "XY error", "µm"), ("contact_overshoot_um", "contact overshoot", "µm"),
            ("puncture_overshoot_um", "puncture overshoot", "µm"), ("duration_s", "duration", "s"))


def _value(value: float | None, unit: str) -> str:
    """`1.5 µm`, `8.6 s`; "—" when the trial did not get that far (or the number is not finite)."""
    if value is None or not math.isfinite(value):
        return "—"
    return f"{value:.1f} {unit}"


def _trial_line(row: dict[str, Any]) -> str:
    """One trial's numbers for the console: `seed5: XY error 0.7 µm, contact overshoot 3.0 µm, ...`, and the
    abort policy's time when it ran (kept apart from the duration, as `rvc-bt run` does)."""
    line = f"{row['name']}: " + ", ".join(f"{label} {_value(row.get(key), unit)}" for key, label, unit in _NUMBERS)
    if row.get("abort_policy_s") is not None:
        line += f", abort policy {_value(row['abort_policy_s'], 's')}"
    return line


def _stats_line(key: str, stat: dict[str, Any] | None) -> str:
    """One statistic across trials: `  contact overshoot   median 3.0 µm, mean 3.0 µm, max 3.0 µm (n=2)`."""
    label, unit = next((label, unit) for k, label, unit in _NUMBERS if k == key)
    if not stat or stat.get("median") is None:
        return f"  {label:<20} —"
    return (f"  {label:<20} median {_value(stat['median'], unit)}, mean {_value(stat['mean'], unit)}, "
            f"max {_value(stat['max'], unit)} (n={stat['n']})")


def run(args: argparse.Namespace) -> int:
    from rvc_bt.report.build import build_report

    folders = [str(p) for p in args.recordings if p.is_dir()]
    if folders:
        raise UsageError(f"report: folder(s), not recordings: {', '.join(folders)} (expected .mcap files)")
    missing = [str(p) for p in args.recordings if not p.is_file()]
    if missing:
        raise UsageError(f"report: no such recording(s): {', '.join(missing)}")
    writable_folder("--out", args.out)  # before reading: an existing file there would fail after the work
    summary = build_report(list(args.recordings), args.out)
    for row in summary["trials"]:
        print(_trial_line(row))
    variants = summary.get("variants") or []
    if len(variants) > 1:
        for v in variants:
            print(f"variant {v['variant']} ({v['stats']['trials']} trials, seeds {v['seeds']}):")
            for key, _label, _unit in _NUMBERS:
                print(_stats_line(key, v["stats"][key]))
    elif "stats" in summary:
        for key, _label, _unit in _NUMBERS:
            print(_stats_line(key, summary["stats"][key]))
    for note in summary.get("notes", []):
        print(f"note: {note}")
    print("duration: from the first state to the end of the tree, as rvc-bt run reports it "
          "(the abort policy's time apart)")
    for path in summary["incomplete"]:
        print(f"note: {path} {summary['shortfalls'][path]}; plotted up to its last readable data, its duration "
              f"left out of the statistics (only a lower bound)")
    for path in summary.get("duplicates", []):
        print(f"note: {path} is a recording already given (the same file or trial): counted once")
    print(f"wrote {len(summary['files'])} figures to {args.out}")
    return 0
