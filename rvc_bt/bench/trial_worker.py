"""A `bench trials` worker: one process that runs trial after trial against one kept simulator.

A fresh `rvc-bt run` per trial pays an interpreter, torch import, simulator start and Zenoh session each
time (seconds). A worker pays them once: it reads eye seeds from stdin (one per line), resets its
`SharedSimulator` to each, runs the tree, records the trial, and answers each seed with one line
`RESULT {json}` (the trial's `rvc-bt run --json` summary) on stdout. Logs go to stderr. EOF on stdin ends it.
`python -m rvc_bt.bench.trial_worker --tree F --out DIR [--motion A,F] [--no-record] [--max-duration S]
[--set NODE.PARAM=VALUE]...`.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

RESULT_PREFIX = "RESULT "


def run_seed(seed: int, tree_path: Path, out_dir: Path, shared: Any, record: bool,
             max_duration_s: float, labels: dict[str, Any] | None = None,
             overrides: Sequence[str] = ()) -> dict[str, Any]:
    """One trial on `seed` against the kept simulator; its summary (a failure record if it raised).

    `labels` go into the recording's metadata beside the seed and the tree's provenance (default: bench
    "trials"); `overrides` are `--set NODE.PARAM=VALUE` texts applied to the tree, as `rvc-bt run` does.
    """
    from rvc_bt.evaluation.trial_summary import provenance, trial_summary
    from rvc_bt.executive.session import TrialOptions, run_trial
    from rvc_bt.recording.attach import RecordingAttachment
    from rvc_bt.tree.load import load_tree

    recording = out_dir / f"trial_{seed}.mcap" if record else None
    attachment = None
    summary: dict[str, Any] | None = None
    try:
        tree = load_tree(tree_path, list(overrides))  # a fresh tree each trial: behaviours keep state
        origin = provenance(tree_path, tree, overrides, None)
        if recording is not None:
            attachment = RecordingAttachment(recording, {"seed": seed, **origin,
                                                         **(labels if labels is not None else {"bench": "trials"})})
        result = run_trial(TrialOptions(tree=tree, seed=seed, attach=attachment, shared=shared,
                                        max_duration_s=max_duration_s))
        summary = {**trial_summary(seed, tree_path, tree, result, recording), "weights": origin["weights"],
                   "overrides": list(overrides)}
        return summary
    except Exception as exc:  # one trial's crash is that trial's failure record; the worker goes on
        return {"outcome": "failure", "seed": seed, "status": "crashed", "reason": f"{type(exc).__name__}: {exc}",
                "recording": str(recording) if recording is not None else None}
    finally:
        if attachment is not None:
            attachment.close(summary)


def main(argv: list[str] | None = None) -> int:
    """Serve seeds from stdin until EOF; exit 0."""
    from rvc_bt.devices.shared_sim import SharedSimulator
    from rvc_bt.log import configure_logging
    from rvc_bt.opencv_threads import limit_opencv_threads

    parser = argparse.ArgumentParser(prog="python -m rvc_bt.bench.trial_worker", description=__doc__)
    parser.add_argument("--tree", type=Path, required=True)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--motion", default=None)
    parser.add_argument("--no-record", action="store_true")
    parser.add_argument("--max-duration", type=float, default=60.0)
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="NODE.PARAM=VALUE")
    args = parser.parse_args(argv)
    configure_logging("json", "warning")
    limit_opencv_threads()

    def _on_sigterm(_signum: int, _frame: object) -> None:
        raise SystemExit(143)  # unwinds through `finally`, which stops the simulator child

    signal.signal(signal.SIGTERM, _on_sigterm)
    args.out.mkdir(parents=True, exist_ok=True)
    shared = SharedSimulator(sim_args=["--motion", args.motion] if args.motion else [])
    print("READY", flush=True)
    try:
        while line := sys.stdin.readline():
            if not line.strip():
                continue
            seed = int(line)
            summary = run_seed(seed, args.tree, args.out, shared, not args.no_record, args.max_duration,
                               overrides=args.overrides)
            print(RESULT_PREFIX + json.dumps(summary), flush=True)
    finally:
        shared.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
