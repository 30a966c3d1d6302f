"""`rvc-bt report RECORDING... --out DIR`: Fig. 3-style PNGs per trial, detector scores, side-by-side stats."""

from __future__ import annotations

import argparse
from pathlib import Path

from rvc_bt.commands._arg_checks import writable_folder
from rvc_bt.errors import UsageError

NAME = "report"
HELP = "plots of recorded trials (paper Fig. 3 style) and statistics across several"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recordings", nargs="+", type=Path, help="trial recordings (.mcap)")
    parser.add_argument("--out", type=Path, required=True, help="folder for the PNGs and summary.json")


def _fmt(stat: dict | None) -> str:
    if not stat or stat.get("median") is None:
        return "—"
    return f"median {stat['median']:.1f}  mean {stat['mean']:.1f}  max {stat['max']:.1f}"


def run(args: argparse.Namespace) -> int:
    from rvc_bt.report.build import build_report

    missing = [str(p) for p in args.recordings if not p.is_file()]
    if missing:
        raise UsageError(f"report: no such recording(s): {', '.join(missing)}")
    writable_folder("--out", args.out)  # before reading: an existing file there would fail after the work
    summary = build_report(list(args.recordings), args.out)
    for row in summary["trials"]:
        print(f"{row['name']}: XY error {row['xy_error_um']}, contact overshoot {row['contact_overshoot_um']}, "
              f"puncture overshoot {row['puncture_overshoot_um']}, duration {row['duration_s']:.1f} s")
    if "stats" in summary:
        st = summary["stats"]
        for key in ("xy_error_um", "contact_overshoot_um", "puncture_overshoot_um", "duration_s"):
            print(f"  {key:<22} {_fmt(st[key])}")
    for path in summary["incomplete"]:
        print(f"note: {path} was cut short (no footer); plotted up to its last flushed data")
    print(f"wrote {len(summary['files'])} figures to {args.out}")
    return 0
