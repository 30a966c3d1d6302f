"""Soak: many consecutive simulated trials in ONE executive process, watching memory and recordings.

`soak(trials, seed, tree)` runs `run_trial` N times (one embedded simulator reset per trial, seeds
seed, seed+1, ...), records every trial to MCAP and reads each recording back, and samples this process's
resident set size (RSS) after every trial. Growth is measured from the end of the first trial (imports,
Zenoh runtime, ProxSuite and OpenCV buffers are warm by then) to the end of the last.
`python -m rvc_bt.bench.soak TRIALS SEED TREE [--json F]`; `rvc-bt bench soak` wires to it.
"""

from __future__ import annotations

import argparse
import json
import resource
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from rvc_bt.log import get_logger

RSS_GROWTH_BOUND_MB = 64.0  # stated bound: growth after the first trial, over the whole soak
_log = get_logger("bench.soak")


def rss_mb() -> float:
    """This process's current resident set size in MiB (Linux /proc; falls back to the peak)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass  # no /proc (not Linux): fall through to getrusage below
    return peak_rss_mb()


def peak_rss_mb() -> float:
    """Peak resident set size of this process so far, MiB (ru_maxrss is KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def soak(trials: int, seed: int, tree: Path, *, out_dir: Path | None = None,
         rss_growth_bound_mb: float = RSS_GROWTH_BOUND_MB, max_duration_s: float = 60.0) -> dict[str, Any]:
    """Run `trials` consecutive trials in this process and report memory, recordings and failures (blocks).

    Args:
        trials: number of trials (>= 1).
        seed: eye seed of the first trial; trial i uses seed + i.
        tree: the tree file every trial runs.
        out_dir: where recordings go (kept); None: a temporary folder, removed afterwards.
        rss_growth_bound_mb: the bound `within_bound` checks (RSS growth after the first trial).
        max_duration_s: each trial's simulated time budget.

    Returns a dict: trials, seed, tree, successes, failures (list of {seed, status, reason}), errors
    (trials that raised), double_punctures, tissue_damage, recordings_readable, recordings_lost,
    rss_mb {start, after_first, end, max, growth_after_first, per_trial}, rss_growth_bound_mb,
    within_bound, wall_s, wall_per_trial_s.

    Raises:
        UsageError: trials < 1 or the tree does not load.
    """
    from rvc_bt.bench.trial_worker import run_seed
    from rvc_bt.devices.shared_sim import SharedSimulator
    from rvc_bt.errors import UsageError
    from rvc_bt.recording.reader import read_recording
    from rvc_bt.tree.load import load_tree

    if trials < 1:
        raise UsageError(f"soak: trials must be >= 1, got {trials}")
    load_tree(tree)  # a tree that does not load fails here, before any trial
    tmp = tempfile.TemporaryDirectory(prefix="rvc-soak-") if out_dir is None else None
    folder = Path(tmp.name) if tmp is not None else Path(out_dir)  # type: ignore[arg-type]
    folder.mkdir(parents=True, exist_ok=True)
    start_rss = rss_mb()
    per_trial: list[float] = []
    failures: list[dict[str, Any]] = []
    errors: list[dict[str, Any]] = []
    successes = double = damage = readable = 0
    lost: list[str] = []
    started = time.monotonic()
    # One simulator and one session for all trials: a Zenoh session closed after carrying frames leaks
    # native memory (rvc_bt/devices/shared_sim.py), which is not what a soak of the executive should measure.
    shared = SharedSimulator()
    try:
        for i in range(trials):
            trial_seed = seed + i
            # The same trial as `bench trials` and `rvc-bt run`: run_trial, recorded, judged by trial_summary.
            summary = run_seed(trial_seed, tree, folder, shared, True, max_duration_s,
                               labels={"bench": "soak", "soak_index": i})
            if summary["status"] == "crashed":
                errors.append({"seed": trial_seed, "error": summary["reason"]})
                _log.error("soak trial raised", seed=trial_seed, error=summary["reason"])
            elif summary["outcome"] == "success":
                successes += 1
            else:
                failures.append({"seed": trial_seed, "status": summary["status"], "reason": summary["reason"]})
            double += bool(summary.get("double_puncture"))
            damage += bool(summary.get("tissue_damage"))
            path = Path(summary["recording"])
            try:
                rec = read_recording(path)
                if rec.count("/rvc/robot/state") > 0:
                    readable += 1
                else:
                    lost.append(f"{path.name}: no robot states ({rec.problem or 'empty'})")
            except Exception as exc:  # an unreadable recording is what the soak looks for
                lost.append(f"{path.name}: {type(exc).__name__}: {exc}")
            if tmp is not None:
                path.unlink(missing_ok=True)
            per_trial.append(round(rss_mb(), 1))
            _log.info("soak trial", index=i, seed=trial_seed, rss_mb=per_trial[-1],
                      wall_s=round(time.monotonic() - started, 1))
    finally:
        shared.close()
        if tmp is not None:
            tmp.cleanup()
    wall = time.monotonic() - started
    growth = per_trial[-1] - per_trial[0]
    return {
        "trials": trials, "seed": seed, "tree": str(tree), "successes": successes, "failures": failures,
        "errors": errors, "double_punctures": double, "tissue_damage": damage,
        "recordings_readable": readable, "recordings_lost": lost,
        "rss_mb": {"start": round(start_rss, 1), "after_first": per_trial[0], "end": per_trial[-1],
                   "max": round(max(peak_rss_mb(), *per_trial), 1), "growth_after_first": round(growth, 1),
                   "per_trial": per_trial},
        "rss_growth_bound_mb": rss_growth_bound_mb,
        "within_bound": growth <= rss_growth_bound_mb and not lost and not errors,
        "wall_s": round(wall, 1), "wall_per_trial_s": round(wall / trials, 2),
    }


def main(argv: list[str] | None = None) -> int:
    """CLI: `python -m rvc_bt.bench.soak TRIALS SEED TREE [--json F]`; exit 0 within the bound, else 1."""
    from rvc_bt.log import configure_logging

    parser = argparse.ArgumentParser(prog="python -m rvc_bt.bench.soak", description=__doc__)
    parser.add_argument("trials", type=int)
    parser.add_argument("seed", type=int)
    parser.add_argument("tree", type=Path)
    parser.add_argument("--json", type=Path, help="write the report here")
    parser.add_argument("--out", type=Path, help="keep the recordings in this folder")
    args = parser.parse_args(argv)
    configure_logging("json", "warning")
    report = soak(args.trials, args.seed, args.tree, out_dir=args.out)
    text = json.dumps(report, indent=2)
    if args.json:
        args.json.write_text(text + "\n")
    print(text)
    return 0 if report["within_bound"] else 1


if __name__ == "__main__":
    sys.exit(main())
