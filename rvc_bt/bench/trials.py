"""`bench_trials`: N randomized simulated eyes (seeds seed..seed+N-1), spread over a pool of worker processes
(one per core, each keeping its simulator), summarized with docs/design.md's `bench trials` keys beside the
paper's numbers. Each trial's summary is what `rvc-bt run --json` writes for that seed.
"""

from __future__ import annotations

import contextlib
import json
import os
import queue
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from tqdm import tqdm

from rvc_bt.bench.trial_worker import RESULT_PREFIX
from rvc_bt.errors import DeviceError, UsageError
from rvc_bt.stats import summarize

# paper (Science Robotics 2025) and docs/design.md targets, printed beside ours
PAPER = {"success": "24/24", "xy_error_um": "22–24 mean", "contact_overshoot_um": "40 mean",
         "puncture_overshoot_um": "26 mean", "duration_s": "< 35"}
TARGET = {"success": "≥ 99 %", "xy_error_um": "median ≤ 5, max ≤ 15", "contact_overshoot_um": "median ≤ 15",
          "puncture_overshoot_um": "median ≤ 10", "duration_s": "every ≤ 20"}


class _Worker:
    """One `trial_worker` process (its own simulator child); `run(seed)` sends a seed and waits for its line."""

    def __init__(self, tree: Path, motion: str | None, out_dir: Path, record: bool, max_duration_s: float,
                 overrides: Sequence[str] = ()) -> None:
        argv = [sys.executable, "-m", "rvc_bt.bench.trial_worker", "--tree", str(tree), "--out", str(out_dir),
                "--max-duration", str(max_duration_s), *(a for o in overrides for a in ("--set", o))]
        if motion:
            argv += ["--motion", motion]
        if not record:
            argv.append("--no-record")
        # kept open for the worker's life (its crash report); stop() closes it
        self._stderr = tempfile.TemporaryFile(mode="w+", prefix="rvc-trial-worker-")  # noqa: SIM115
        self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._stderr,
                                     text=True, bufsize=1, env={**os.environ, "OMP_NUM_THREADS": "1"})
        self._lines: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._read, daemon=True, name="trial-worker-stdout").start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._lines.put(line)
        self._lines.put(None)  # EOF: the worker exited

    def run(self, seed: int, timeout_s: float) -> dict[str, Any] | str:
        """The seed's summary, or why there is none (the worker died or timed out; it is then stopped)."""
        assert self.proc.stdin is not None
        try:
            self.proc.stdin.write(f"{seed}\n")
            self.proc.stdin.flush()
        except OSError as exc:
            return f"worker not running ({exc}): {self.stderr_tail()}"
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                line = self._lines.get(timeout=max(deadline - time.monotonic(), 0.0))
            except queue.Empty:
                tail = self.stderr_tail()
                self.stop(kill=True)
                return f"timed out after {timeout_s:.0f} s: {tail}"
            if line is None:
                tail = self.stderr_tail()
                self.stop()
                return f"worker exited with code {self.proc.returncode}: {tail}"
            if line.startswith(RESULT_PREFIX):
                return dict(json.loads(line[len(RESULT_PREFIX):]))

    def stderr_tail(self, limit: int = 1500) -> str:
        self._stderr.flush()
        self._stderr.seek(0)
        return self._stderr.read()[-limit:]

    def stop(self, kill: bool = False) -> None:
        """Close its stdin (it finishes its trial and exits; SIGTERM after 15 s), or terminate it now.

        SIGTERM lets the worker's `finally` stop its simulator child; SIGKILL only if that hangs too.
        """
        with contextlib.suppress(OSError):
            if self.proc.stdin is not None:
                self.proc.stdin.close()
        if kill:
            self.proc.terminate()
        try:
            self.proc.wait(15.0)
        except subprocess.TimeoutExpired:
            self.proc.terminate()
            try:
                self.proc.wait(10.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._stderr.close()


def _serve(seeds: queue.Queue[int], done: queue.Queue[dict[str, Any]], make: Callable[[], _Worker],
           out_dir: Path, timeout_s: float) -> None:
    """One pool slot: take seeds until none are left; a dead or stuck worker is replaced."""
    worker: _Worker | None = None
    try:
        while True:
            try:
                seed = seeds.get_nowait()
            except queue.Empty:
                return
            try:
                if worker is None:
                    worker = make()
                result = worker.run(seed, timeout_s)
            except Exception as exc:  # a pool slot never dies with a seed in hand: that seed is a failure
                result = f"{type(exc).__name__}: {exc}"
                if worker is not None:
                    with contextlib.suppress(Exception):
                        worker.stop(kill=True)
            if isinstance(result, str):
                worker = None  # stopped by run(); the next seed gets a fresh one
                result = {"outcome": "failure", "seed": seed, "status": "crashed", "reason": result}
            (out_dir / f"trial_{seed}.json").write_text(json.dumps(result, indent=2) + "\n")
            done.put(result)
    finally:
        if worker is not None:
            worker.stop()


def bench_trials(trials: int, seed: int, tree: Path, motion: str | None, out_dir: Path,
                 workers: int | None = None, record: bool = True, timeout_s: float = 600.0,
                 progress: bool = True, max_duration_s: float = 60.0, overrides: Sequence[str] = ()) -> dict[str, Any]:
    """Run `trials` trials on seeds seed.. and summarize them (blocks).

    Args:
        workers: parallel worker processes (default: the number of cores). Each keeps one executive
            session and one simulator child across its trials (`rvc_bt.bench.trial_worker`); in lockstep
            the two alternate, so one worker keeps about one core busy.
        record: record each trial to `out_dir/trial_SEED.mcap`.
        timeout_s: wall-clock bound of one trial; a worker past it is stopped and replaced.
        overrides: `--set NODE.PARAM=VALUE` texts for every trial (checked here, before any worker starts).

    Returns:
        docs/design.md's `bench trials` keys, plus `per_trial` (each run's summary) and `failures` (seeds).
    """
    if trials < 1:
        raise UsageError(f"bench trials: --trials must be >= 1, got {trials}")
    if not tree.is_file():
        raise UsageError(f"bench trials: tree {str(tree)!r} not found")
    from rvc_bt.tree.load import load_tree

    load_tree(tree, list(overrides))  # a bad tree or --set: TreeError (exit 2) before any worker starts
    out_dir.mkdir(parents=True, exist_ok=True)
    workers = max(1, min(workers or os.cpu_count() or 1, trials))
    started = time.monotonic()
    results: list[dict[str, Any]] = []
    seeds: queue.Queue[int] = queue.Queue()
    for s in range(seed, seed + trials):
        seeds.put(s)
    done: queue.Queue[dict[str, Any]] = queue.Queue()

    def make() -> _Worker:
        return _Worker(tree, motion, out_dir, record, max_duration_s, overrides)

    slots = [threading.Thread(target=_serve, args=(seeds, done, make, out_dir, timeout_s), daemon=True,
                              name=f"trials-slot-{i}") for i in range(workers)]
    for slot in slots:
        slot.start()
    bar = tqdm(total=trials, desc="trials", unit="trial", disable=not progress, file=sys.stderr)
    while len(results) < trials:
        try:
            result = done.get(timeout=1.0)
        except queue.Empty:
            if not any(slot.is_alive() for slot in slots) and done.empty():
                raise DeviceError(f"bench trials: every worker slot stopped after {len(results)} of "
                                  f"{trials} trials") from None
            continue
        results.append(result)
        ok = sum(r.get("outcome") == "success" for r in results)
        bar.set_postfix(success=f"{ok}/{len(results)}")
        bar.update(1)
    bar.close()
    for slot in slots:
        slot.join()
    results.sort(key=lambda r: r["seed"])
    wall_s = time.monotonic() - started

    summary: dict[str, Any] = {"trials": trials, "seed": seed, "tree": str(tree), "overrides": list(overrides),
                               "motion": motion, **trial_statistics(results, trials), "wall_s": wall_s,
                               "workers": workers, "per_trial": results}
    (out_dir / "bench_trials.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def trial_statistics(results: list[dict[str, Any]], trials: int) -> dict[str, Any]:
    """The bench's statistics of per-trial summaries (`rvc-bt run`'s) of `trials` trials asked for: successes,
    the numbers' statistics, safety counts and the failed seeds. XY error and overshoots count every trial
    that measured them; the duration counts successful trials only (an aborted trial ends early and would
    pass for a fast one)."""

    def values(key: str, only_successes: bool = False) -> list[float]:
        return [float(r[key]) for r in results
                if r.get(key) is not None and (not only_successes or r.get("outcome") == "success")]

    successes = sum(r.get("outcome") == "success" for r in results)
    return {
        "successes": successes,
        "success_rate": successes / trials,
        "xy_error_um": summarize(values("xy_error_um")),
        "contact_overshoot_um": summarize(values("contact_overshoot_um")),
        "puncture_overshoot_um": summarize(values("puncture_overshoot_um")),
        "duration_s": summarize(values("duration_s", only_successes=True)),
        "duration_s_all_trials": summarize(values("duration_s")),
        "double_punctures": sum(bool(r.get("double_puncture")) for r in results),
        "tissue_damage": sum(bool(r.get("tissue_damage")) for r in results),
        "rcm_error_max_um": max(values("rcm_error_max_um"), default=None),
        "failures": [r["seed"] for r in results if r.get("outcome") != "success"],
    }


def _stat(stat: dict[str, Any]) -> str:
    if stat.get("median") is None:
        return "—"
    return f"median {stat['median']:.1f}, mean {stat['mean']:.1f}, max {stat['max']:.1f}"


def trials_table(summary: dict[str, Any]) -> str:
    """The printed table: ours beside the paper's numbers and docs/design.md's targets."""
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
    """Whether the bench met docs/design.md's targets (the exit code of `rvc-bt bench trials`)."""
    xy, contact, puncture, dur = (summary[k] for k in ("xy_error_um", "contact_overshoot_um",
                                                       "puncture_overshoot_um", "duration_s"))
    return bool(summary["success_rate"] >= 0.99 and xy["median"] is not None and xy["median"] <= 5
                and xy["max"] <= 15 and contact["median"] is not None and contact["median"] <= 15
                and puncture["median"] is not None and puncture["median"] <= 10 and dur["max"] <= 20
                and summary["double_punctures"] == 0 and summary["tissue_damage"] == 0)
