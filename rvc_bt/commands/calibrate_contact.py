"""`rvc-bt calibrate-contact [RECORDING...]`: choose the NCC contact threshold γ from lowering runs.

With recordings (trace files from `--save`), γ comes from them. Without, it generates `--runs` lowerings
in the simulator (the detector does not stop the robot; truth labels each frame) — the paper chose γ from
14 contact events. It prints γ, the pre-contact drop ceiling, the post-contact floor and the margin between
them; exit 0 when one γ separates every run, 1 when none does (γ is then set to avoid false contacts).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from rvc_bt.commands._arg_checks import int_at_least, positive_finite, writable_file
from rvc_bt.summary_file import write_summary

NAME = "calibrate-contact"
HELP = "choose the NCC contact threshold gamma from recorded (or generated) lowering runs"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recordings", nargs="*", type=Path, metavar="RECORDING",
                        help="JSON trace files written by --save, not .mcap trial recordings "
                             "(none: generate runs in the simulator)")
    parser.add_argument("--runs", type=int, default=14, help="lowerings to generate when no recording is given")
    parser.add_argument("--seed", type=int, default=0, help="first eye seed of generated runs")
    parser.add_argument("--within-um", type=float, default=10.0,
                        help="the drop must exceed γ within this Z travel after contact (µm)")
    parser.add_argument("--save", type=Path, default=None, help="write the generated traces to this file")
    parser.add_argument("--json", type=Path, help="write the choice as JSON to this file")


def run(args: argparse.Namespace) -> int:
    from rvc_bt.evaluation.gamma_choice import ContactTrace, choose_gamma, load_traces, save_traces

    int_at_least("--runs", args.runs, 1)
    int_at_least("--seed", args.seed, 0)  # the simulator's eye generator takes non-negative seeds only
    positive_finite("--within-um", args.within_um)
    for flag, path in (("--save", args.save), ("--json", args.json)):
        if path is not None:  # before the runs: a path that fails after them would lose what they measured
            writable_file(flag, path)
    traces: list[ContactTrace] = []
    if args.recordings:
        for path in args.recordings:
            traces += load_traces(path)
    else:
        from rvc_bt.evaluation.contact_eval import lowering_runs
        from rvc_bt.perception.contact_ncc import NccSettings

        runs = lowering_runs(args.runs, args.seed, NccSettings(gamma=0.999), stop_on_contact=False)
        traces = [ContactTrace(r.seed, tuple(r.drops), tuple(r.in_contact), tuple(r.travel_um)) for r in runs]
        if args.save is not None:
            save_traces(args.save, traces)
    choice = choose_gamma(traces, within_um=args.within_um)
    print(f"calibrate-contact: {choice.runs} runs ({choice.contact_runs} with contact): γ = {choice.gamma:.4f}; "
          f"pre-contact drop ceiling {choice.pre_contact_ceiling:.4f}, post-contact floor (≤ {args.within_um} µm) "
          f"{choice.post_contact_floor:.4f}, margin {choice.margin:+.4f}"
          + ("" if choice.separates else " — NO γ separates pre- from post-contact on these runs"))
    if args.json:
        write_summary("--json", args.json, choice.as_dict())
    return 0 if choice.separates else 1
