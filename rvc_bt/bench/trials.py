"""`bench_trials`: N randomized simulated eyes (seeds seed..seed+N-1), each a full `rvc-bt run` in its own
process, parallel across cores, summarized with DESIGN.md's `bench trials` keys beside the paper's numbers.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from tqdm import tqdm

from rvc_bt.errors import UsageError
from rvc_bt.stats import summarize

# paper (Science Robotics 2025) and DESIGN.md targets, printed beside ours
PAPER = {"success": "24/24", "xy_error_um": "22–24 mean", "contact_overshoot_um": "40 mean",
         "puncture_overshoot_um": "26 mean", "duration_s": "< 35"}
TARGET = {"success": "≥ 99 %", "xy_error_um": "median ≤ 5, max ≤ 15", "contact_overshoot_um": "median ≤ 15",
          "puncture_overshoot_um": "median ≤ 10", "duration_s": "every ≤ 20"}


def _run_one(seed: int, tree: Path, motion: str | None, out_dir: Path, record: bool,
             timeout_s: float) -> dict[str, Any]:
    """One trial as `rvc-bt run` in a fresh interpreter; its summary JSON (or a failure record)."""
    out = out_dir / f"trial_{seed}.json"
    argv = [sys.executable, "-m", "rvc_bt.cli", "--log-format", "json", "--log-level", "warning", "run",
            str(tree), "--seed", str(seed), "--json", str(out)]
    if motion:
        argv += ["--motion", motion]
    if record:
        argv += ["--record", str(out_dir / f"trial_{seed}.mcap")]
    try:
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s,
                              env={**os.environ, "OMP_NUM_THREADS": "1"})
        code, err = proc.returncode, proc.stderr
    except subprocess.TimeoutExpired as exc:
        tail = exc.stderr.decode(errors="replace") if isinstance(exc.stderr, bytes) else (exc.stderr or "")
        code, err = -1, f"timed out after {timeout_s:.0f} s: {tail}"
    if code in (0, 1) and out.is_file():
        return json.loads(out.read_text())
    failure = {"outcome": "failure", "seed": seed, "status": "crashed", "exit_code": code,
               "reason": (err or "")[-1500:]}
    out.write_text(json.dumps(failure, indent=2) + "\n")
    return failure


def bench_trials(trials: int, seed: int, tree: Path, motion: str | None, out_dir: Path,
                 workers: int | None = None, record: bool = False, timeout_s: float = 600.0,
                 progress: bool = True) -> dict[str, Any]:
    """Run `trials` trials on seeds seed.. and summarize them (blocks).

    Args:
        workers: parallel trials (default: the number of cores; each trial is two processes, the
            executive and its simulator).
        record: pass `--record out_dir/trial_SEED.mcap` to each run (once `rvc-bt run` has the flag).

    Returns:
        DESIGN.md's `bench trials` keys, plus `per_trial` (each run's summary) and `failures` (seeds).
    """
    if trials < 1:
        raise UsageError(f"bench trials: --trials must be >= 1, got {trials}")
    if not tree.is_file():
        raise UsageError(f"bench trials: tree {str(tree)!r} not found")
    out_dir.mkdir(parents=True, exist_ok=True)
    workers = max(1, workers or os.cpu_count() or 1)
    started = time.monotonic()
    results: list[dict[str, Any]] = []
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(_run_one, s, tree, motion, out_dir, record, timeout_s)
                   for s in range(seed, seed + trials)]
        bar = tqdm(total=trials, desc="trials", unit="trial", disable=not progress, file=sys.stderr)
        for future in as_completed(futures):
            result = future.result()
            results.append(result)
            ok = sum(r.get("outcome") == "success" for r in results)
            bar.set_postfix(success=f"{ok}/{len(results)}")
            bar.update(1)
        bar.close()
    results.sort(key=lambda r: r["seed"])
    wall_s = time.monotonic() - started

    def values(key: str) -> list[float]:
        return [float(r[key]) for r in results if r.get(key) is not None]

    successes = sum(r.get("outcome") == "success" for r in results)
    summary: dict[str, Any] = {
        "trials": trials,
        "seed": seed,
        "tree": str(tree),
        "motion": motion,
        "successes": successes,
        "success_rate": successes / trials,
        "xy_error_um": summarize(values("xy_error_um")),
        "contact_overshoot_um": summarize(values("contact_overshoot_um")),
        "puncture_overshoot_um": summarize(values("puncture_overshoot_um")),
        "duration_s": summarize(values("duration_s")),
        "double_punctures": sum(bool(r.get("double_puncture")) for r in results),
        "tissue_damage": sum(bool(r.get("tissue_damage")) for r in results),
        "rcm_error_max_um": max(values("rcm_error_max_um"), default=None),
        "wall_s": wall_s,
        "workers": workers,
        "failures": [r["seed"] for r in results if r.get("outcome") != "success"],
        "per_trial": results,
    }
    (out_dir / "bench_trials.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _stat(stat: dict[str, Any]) -> str:
    if stat.get("median") is None:
        return "—"
    return f"median {stat['median']:.1f}, mean {stat['mean']:.1f}, max {stat['max']:.1f}"


def trials_table(summary: dict[str, Any]) -> str:
    """The printed table: ours beside the paper's numbers and DESIGN.md's targets."""
    rows = [("", "ours", "paper", "target"),
            ("success", f"{summary['successes']}/{summary['trials']} ({summary['success_rate']:.0%})",
             PAPER["success"], TARGET["success"])]
    for key, label in (("xy_error_um", "XY error (µm)"), ("contact_overshoot_um", "contact overshoot (µm)"),
                       ("puncture_overshoot_um", "puncture overshoot (µm)"), ("duration_s", "duration (s, sim)")):
        rows.append((label, _stat(summary[key]), PAPER[key], TARGET[key]))
    rows.append(("double punctures", str(summary["double_punctures"]), "none", "0"))
    rows.append(("tissue damage", str(summary["tissue_damage"]), "none", "0"))
    rcm = summary["rcm_error_max_um"]
    rows.append(("RCM error max (µm)", "—" if rcm is None else f"{rcm:.2f}", "", ""))
    rows.append(("wall time (s)", f"{summary['wall_s']:.0f} ({summary['workers']} workers)", "", ""))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    return "\n".join("  ".join(cell.ljust(w) for cell, w in zip(r, widths, strict=True)) for r in rows)


def trials_ok(summary: dict[str, Any]) -> bool:
    """Whether the bench met DESIGN.md's targets (the exit code of `rvc-bt bench trials`)."""
    xy, contact, puncture, dur = (summary[k] for k in ("xy_error_um", "contact_overshoot_um",
                                                       "puncture_overshoot_um", "duration_s"))
    return bool(summary["success_rate"] >= 0.99 and xy["median"] is not None and xy["median"] <= 5
                and xy["max"] <= 15 and contact["median"] is not None and contact["median"] <= 15
                and puncture["median"] is not None and puncture["median"] <= 10 and dur["max"] <= 20
                and summary["double_punctures"] == 0 and summary["tissue_damage"] == 0)
