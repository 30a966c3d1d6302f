"""`rvc-bt bench trials|mpc|sim|latency`: benchmarks that print a table and write `--json F`."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

from rvc_bt.commands._arg_checks import int_at_least, positive_finite, writable_file, writable_folder
from rvc_bt.commands.sim import parse_motion
from rvc_bt.errors import UsageError
from rvc_bt.summary_file import write_summary

NAME = "bench"
DEFAULT_TRIALS = 200
DEFAULT_LATENCY_EYES = 3
HELP = "benchmarks: mpc (controller), sim (simulator speed), trials, latency, soak (memory over many trials)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("which", choices=("trials", "mpc", "sim", "latency", "soak"), help="what to measure")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the scenario")
    parser.add_argument("--json", type=Path, help="write the summary as JSON to this file")
    parser.add_argument("--procedures", type=int, default=5, help="mpc: number of randomized procedures")
    parser.add_argument("--horizon", type=int, default=10, help="mpc: horizon length in control steps")
    parser.add_argument("--duration", type=float, default=10.0, help="sim: simulated seconds to run")
    parser.add_argument("--repeat", type=int, default=3,
                        help="sim: runs with rendering to take the median of (each on a fresh simulator; default 3)")
    parser.add_argument("--trials", type=int, default=None,
                        help=f"trials, soak: number of simulated eyes (default {DEFAULT_TRIALS}); latency: eyes run "
                             f"one after another (default {DEFAULT_LATENCY_EYES}: ~{DEFAULT_LATENCY_EYES * 240} "
                             "frames, so the p99 is not just the third-largest of one trial's ~240)")
    parser.add_argument("--tree", type=Path, default=Path("trees/cannulation.yaml"),
                        help="trials/latency: the tree to run (default trees/cannulation.yaml)")
    parser.add_argument("--motion", help="trials: eye motion AMPLITUDE_UM,FREQ_HZ")
    parser.add_argument("--out", type=Path, default=Path("bench-trials"),
                        help="trials: directory for every trial's JSON summary and recording")
    parser.add_argument("--workers", type=int, help="trials: parallel trials (default: the number of cores)")
    parser.add_argument("--no-record", action="store_true", help="trials: do not record each trial")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="trials: override a node's parameter in every trial, as `rvc-bt run --set` (repeatable)")


def _defaults_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(add_help=False)
    add_arguments(parser)
    return parser


_DEFAULTS_PARSER = _defaults_parser()  # the flags' defaults, to tell which ones a command line set


def _print_stat(name: str, stat: dict[str, Any], unit: str) -> None:
    if stat.get("median") is None:
        print(f"  {name:<18} (no samples)")
        return
    print(f"  {name:<18} median {stat['median']:9.1f}  mean {stat['mean']:9.1f}  p95 {stat['p95']:9.1f}  "
          f"p99 {stat['p99']:9.1f}  max {stat['max']:9.1f} {unit}")


# The flags (argparse dests) each bench reads besides --seed and --json; any other one set is refused.
_USES = {
    "mpc": ("procedures", "horizon"),
    "sim": ("duration", "repeat"),
    "trials": ("trials", "tree", "motion", "out", "workers", "no_record", "overrides"),
    "latency": ("trials", "tree"),
    "soak": ("trials", "tree"),
}


def _flag(dest: str) -> str:
    return "--set" if dest == "overrides" else "--" + dest.replace("_", "-")


def _refuse_unused_flags(args: argparse.Namespace, defaults: argparse.Namespace) -> None:
    """A flag the chosen bench does not read (`bench mpc --tree T`) is an error, not silently ignored."""
    unused = [dest for which, dests in _USES.items() if which != args.which for dest in dests
              if dest not in _USES[args.which] and getattr(args, dest) != getattr(defaults, dest)]
    if unused:
        named = ", ".join(f"{_flag(d)} (used by bench {', '.join(w for w, ds in _USES.items() if d in ds)})"
                          for d in dict.fromkeys(unused))
        raise UsageError(f"bench {args.which} does not use {named}")


def _check_flags(args: argparse.Namespace) -> None:
    """Refuse bad values before any bench starts (UsageError, exit 2), so none is lost to a late traceback.

    A flag the chosen bench does not read is refused; every numeric flag is checked whichever bench runs
    (their defaults all pass); the output folder only for `trials`, the one bench that writes there.
    """
    _refuse_unused_flags(args, _DEFAULTS_PARSER.parse_args([args.which]))
    int_at_least("--seed", args.seed, 0)  # numpy's generators and the simulator's eyes take seeds >= 0
    int_at_least("--procedures", args.procedures, 1)
    int_at_least("--horizon", args.horizon, 1)
    positive_finite("--duration", args.duration)
    int_at_least("--repeat", args.repeat, 1)
    if args.trials is not None:
        # soak measures growth after the first trial: one trial has none to measure
        int_at_least("--trials", args.trials, 2 if args.which == "soak" else 1)
    if args.workers is not None:  # 0 would silently mean "one per core"
        int_at_least("--workers", args.workers, 1)
    if args.motion is not None:  # the simulator child's refusal would only read "did not become ready"
        parse_motion(args.motion)
    if args.which == "trials":
        writable_folder("--out", args.out)
    if args.json:
        writable_file("--json", args.json)


def _print_latency_verdict(verdict: dict[str, Any]) -> None:
    parts = []
    for key, label in (("frame_to_command_ms", "p99"), ("frame_to_command_cnn_ms", "with CNN p99")):
        t = verdict["targets"][key]
        measured = "no samples" if t["p99_ms"] is None else f"{t['p99_ms']:.1f} ms"
        met = "" if t["met"] is None else (": met" if t["met"] else ": NOT met")
        parts.append(f"{label} {measured} (target <= {t['target_p99_ms']:.0f} ms){met}")
    print("  verdict            " + "; ".join(parts))


def run(args: argparse.Namespace) -> int:
    _check_flags(args)
    summary: dict[str, Any]
    if args.which == "mpc":
        from rvc_bt.bench.mpc_bench import bench_mpc

        summary = bench_mpc(seed=args.seed, procedures=args.procedures, horizon=args.horizon)
        print(f"MPC: horizon {summary['horizon']}, {summary['variables']} variables, "
              f"{summary['inequalities']} inequalities, {summary['solves']} closed-loop solves")
        _print_stat("solve_us (QP)", summary["solve_us"], "µs")
        _print_stat("tick_us (whole)", summary["tick_us"], "µs")
        print(f"  RCM error max      {summary['rcm_error_max_um']:.2f} µm   statuses {summary['statuses']}")
        ok = summary["rcm_error_max_um"] <= 10.0 and set(summary["statuses"]) == {"solved"}
    elif args.which == "sim":
        from rvc_bt.bench.sim_bench import bench_sim_runs, shared_machine_notes

        summary = bench_sim_runs(seed=args.seed, duration_s=args.duration, repeats=args.repeat)
        runs = ", ".join(f"{f:.1f}" for f in summary["realtime_factor_runs"])
        verdict = "met" if summary["target_met"] else "NOT met"
        print(f"Simulator (lockstep, rendering, over Zenoh): seed {args.seed}, {summary['sim_s']:.0f} s simulated, "
              f"{summary['repeats']} runs")
        print(f"  realtime factor    median {summary['realtime_factor']:.1f}   runs {runs}   "
              f"target >= {summary['target_realtime_factor']:.0f}: {verdict}")
        print(f"  frames/s           median {summary['frames_per_s']:.0f}")
        print(f"  physics only       realtime factor {summary['physics_only_realtime_factor']:.1f} "
              f"(rendering takes {100 * summary['render_share_of_wall']:.0f} % of the wall time)")
        sim_cpu = summary["simulator_cpu_share"]
        others, steal = summary["other_processes_cpu_share"], summary["host_steal_share"]
        print(f"  CPU (cores busy)   simulator {'n/a' if sim_cpu is None else f'{sim_cpu:.2f}'}, "
              f"bench client {summary['client_cpu_share']:.2f}, "
              f"other processes {'n/a' if others is None else f'{others:.2f}'}, of {os.cpu_count()}; "
              f"hypervisor steal {'n/a' if steal is None else f'{100 * steal:.1f} %'} of CPU time")
        threads = summary["simulator_threads"]
        if threads:  # the median run's: the lockstep thread first, then whatever else kept a core busy
            print("  simulator threads  " + ", ".join(f"{t['cpu_share']:.2f} ({t['name']} {t['tid']})"
                                                    for t in threads[:4]) + " cores (median run, busiest first)")
        host = summary["host_reference"]
        print("  host reference     " + "; ".join(
            f"{when}: Python loop {ref['python_loop_ms']:.1f} ms, OpenCV frame pass "
            f"{ref['opencv_frame_pass_ms']:.3f} ms" for when, ref in host.items())
            + " (lower is faster; compare between runs and hosts)")
        loops = (host["before"]["python_loop_ms"], host["after"]["python_loop_ms"])
        summary["notes"] = shared_machine_notes(others, steal, loops, threads)  # in the JSON as well
        for line in summary["notes"]:
            print(f"  note: {line}")
        ok = True  # a measurement: the verdict is printed and in the JSON (a busy host swings it)
    elif args.which == "trials":
        from rvc_bt.bench.trials import bench_trials, trials_ok, trials_table

        trials = DEFAULT_TRIALS if args.trials is None else args.trials
        summary = bench_trials(trials, args.seed, args.tree, args.motion, args.out, workers=args.workers,
                               record=not args.no_record, overrides=args.overrides)
        print(trials_table(summary))
        ok = trials_ok(summary)
    elif args.which == "soak":
        from rvc_bt.bench.soak import soak

        summary = soak(DEFAULT_TRIALS if args.trials is None else args.trials, args.seed, args.tree)
        rss = summary["rss_mb"]
        print(f"Soak: {summary['trials']} trials in one process, {summary['successes']} succeeded, "
              f"{summary['recordings_readable']} recordings readable, {len(summary['recordings_lost'])} lost; "
              f"RSS {rss['after_first']} → {rss['end']} MiB (growth {rss['growth_after_first']} MiB, bound "
              f"{summary['rss_growth_bound_mb']} MiB), {summary['wall_per_trial_s']} s per trial")
        ok = bool(summary["within_bound"])
    else:
        from rvc_bt.bench import latency

        summary = latency.bench_latency(args.seed, args.tree,
                                        DEFAULT_LATENCY_EYES if args.trials is None else args.trials)
        _print_stat("frame_to_command_ms", summary["frame_to_command_ms"], "ms")
        _print_stat("with CNN", summary["frame_to_command_cnn_ms"], "ms")
        targets = latency.latency_verdict(summary)
        summary.update(targets)
        _print_latency_verdict(targets)
        # A measurement, like `bench sim`: a shared, noisy host swings the p99, so a missed target is printed
        # and in the JSON but exits 0; only a bench that measured nothing at all failed.
        ok = targets["samples"] > 0
        if not ok:
            print("bench latency: no frame→command latency was measured (no frame reached a tick)", file=sys.stderr)
    if args.json:
        write_summary("--json", args.json, summary)
    return 0 if ok else 1
