"""`rvc-bt eval tip|contact|puncture --runs N --seed S [--json F]`: perception against simulator truth.

Each evaluation starts its own simulator (a child process over Zenoh, lockstep) unless `--connect EP`
points at a running one, and reports the statistics of docs/design.md's JSON table. Exit 0 when the targets
of issue 4 hold (tip: median ≤ 0.5 px, p95 ≤ 1.5 px; contact: median ≤ 15 µm, max ≤ 30 µm, no false
contact, none missed), 1 when they do not.
"""

from __future__ import annotations

import argparse
import importlib
import json
from pathlib import Path
from typing import Any

from rvc_bt.commands._arg_checks import int_at_least, writable_file
from rvc_bt.errors import NotAvailableError, UsageError
from rvc_bt.summary_file import write_summary

NAME = "eval"
HELP = "evaluate perception on simulated procedures: tip localization, contact detection, puncture"

TIP_MEDIAN_PX, TIP_P95_PX = 0.5, 1.5
CONTACT_MEDIAN_UM, CONTACT_MAX_UM = 15.0, 30.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("which", choices=("tip", "contact", "puncture"), help="what to evaluate")
    parser.add_argument("--runs", type=int, default=10, help="number of simulated procedures (eyes)")
    parser.add_argument("--seed", type=int, default=5000, help="first eye seed (tuning used 0-3999)")
    parser.add_argument("--json", type=Path, help="write the summary as JSON to this file")
    parser.add_argument("--connect", action="append", default=[], metavar="EP",
                        help="use a running simulator at this Zenoh endpoint instead of starting one")
    parser.add_argument("--gamma", type=float, default=None, help="contact: NCC drop threshold γ")
    parser.add_argument("--speed-mm-s", type=float, default=None,
                        help="contact: lowering speed; puncture: insertion speed along the needle (mm/s)")
    parser.add_argument("--weights", type=Path, default=None,
                        help="puncture: weights to evaluate (default: the shipped ones), e.g. a retrained .pt")


# Which evaluation reads each optional flag: any other refuses it rather than ignore it.
_FLAG_USERS = {"gamma": ("contact",), "speed_mm_s": ("contact", "puncture"), "weights": ("puncture",)}


def _refuse_unused(args: argparse.Namespace) -> None:
    unused = [name for name, users in _FLAG_USERS.items()
              if getattr(args, name) is not None and args.which not in users]
    if unused:
        flags = ", ".join(f"--{n.replace('_', '-')} (used by eval {'/'.join(_FLAG_USERS[n])})" for n in unused)
        raise UsageError(f"eval {args.which} does not use {flags}")


def _stat_line(name: str, stat: dict[str, Any], unit: str) -> str:
    if stat.get("median") is None:
        return f"  {name:<12} (no samples)"
    return (f"  {name:<12} median {stat['median']:.3f}  mean {stat['mean']:.3f}  p95 {stat['p95']:.3f}  "
            f"max {stat['max']:.3f} {unit}")


def run(args: argparse.Namespace) -> int:
    if args.runs < 1:
        raise UsageError(f"--runs {args.runs}: expected at least 1")
    _refuse_unused(args)
    int_at_least("--seed", args.seed, 0)  # the simulator's eye generator takes non-negative seeds only
    if args.json:  # checked now: a path that fails after the evaluation would lose its summary
        writable_file("--json", args.json)
    connect = tuple(args.connect)
    summary: dict[str, Any]
    if args.which == "tip":
        from rvc_bt.evaluation.tip_eval import evaluate_tip

        summary = evaluate_tip(args.runs, args.seed, connect)
        err = summary["error_px"]
        print(f"eval tip: {summary['runs']} runs, {summary['frames']} frames, {summary['lost']} not visible")
        print(_stat_line("error_px", err, "px"))
        print(_stat_line("  z<=0.5mm", summary["error_px_working_band"], "px"))
        print(_stat_line("frame_ms", summary["frame_ms"], "ms"))
        ok = err["median"] is not None and err["median"] <= TIP_MEDIAN_PX and err["p95"] <= TIP_P95_PX
    elif args.which == "contact":
        from rvc_bt.evaluation.contact_eval import LOWER_SPEED_M_S, evaluate_contact
        from rvc_bt.perception.contact_ncc import NccSettings

        if args.gamma is not None and not 0.0 < args.gamma < 1.0:  # NaN included
            raise UsageError(f"--gamma {args.gamma}: expected a number between 0 and 1 (the relative NCC drop)")
        settings = NccSettings() if args.gamma is None else NccSettings(gamma=args.gamma)
        speed = LOWER_SPEED_M_S if args.speed_mm_s is None else args.speed_mm_s * 1e-3
        if not 0 < speed <= 1e-3:
            raise UsageError(f"--speed-mm-s {args.speed_mm_s}: expected 0 < speed <= 1 mm/s")
        summary = evaluate_contact(args.runs, args.seed, settings, connect, speed)
        over = summary["overshoot_um"]
        print(f"eval contact: {summary['runs']} runs at {summary['speed_mm_s']:.3f} mm/s, γ = {summary['gamma']}: "
              f"{summary['false_contacts']} false contacts, {summary['missed']} missed, "
              f"{summary['punctured']} punctured, {summary['device_errors']} device errors")
        print(_stat_line("overshoot_um", over, "µm"))
        print(_stat_line("ncc_ms", summary["ncc_ms"], "ms"))
        ok = (over["median"] is not None and over["median"] <= CONTACT_MEDIAN_UM and over["max"] <= CONTACT_MAX_UM
              and summary["false_contacts"] == 0 and summary["missed"] == 0 and summary["device_errors"] == 0)
    else:
        summary = _evaluate_puncture(args, connect)
        print(f"eval puncture: {json.dumps({k: v for k, v in summary.items() if k != 'per_run'})}")
        ok = bool(summary.get("ok", True))
    if args.json:
        write_summary("--json", args.json, summary)
    return 0 if ok else 1


def _evaluate_puncture(args: argparse.Namespace, connect: tuple[str, ...]) -> dict[str, Any]:
    """Delegate to the puncture evaluation (issue 5) when this build has it."""
    try:
        module = importlib.import_module("rvc_bt.evaluation.puncture_eval")
        evaluate = module.evaluate_puncture
    except (ImportError, AttributeError) as exc:
        raise NotAvailableError(f"`eval puncture` needs the puncture detector (issue 5), not in this build: {exc}"
                                ) from None
    kwargs: dict[str, Any] = {}
    if args.speed_mm_s is not None:
        if not 0 < args.speed_mm_s <= 1.0:  # NaN included
            raise UsageError(f"--speed-mm-s {args.speed_mm_s}: expected 0 < speed <= 1 mm/s")
        kwargs["speed_m_s"] = args.speed_mm_s * 1e-3
    if args.weights is not None:
        from rvc_bt.puncture.detector import load_weights

        load_weights(args.weights)  # a missing or foreign file: exit 2 before any simulator starts
        kwargs["weights"] = args.weights
    result: dict[str, Any] = evaluate(args.runs, args.seed, connect=connect, **kwargs)
    from rvc_bt.puncture.detector import default_weights_path

    result["weights"] = str(args.weights if args.weights is not None else default_weights_path())
    return result
