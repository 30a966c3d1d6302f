"""`rvc-bt train puncture --data DIR --out F`: train the puncture network (seeded, progress bar, checkpoints)."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from rvc_bt.commands._arg_checks import int_at_least, positive_finite, writable_file
from rvc_bt.errors import UsageError
from rvc_bt.summary_file import write_summary

NAME = "train"
HELP = "train a perception model (puncture CNN) on a generated dataset"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("which", choices=("puncture",), help="which model")
    parser.add_argument("--data", type=Path, required=True, help="dataset directory from `rvc-bt dataset`")
    parser.add_argument("--out", type=Path, required=True, help="weights file to write (.pt)")
    parser.add_argument("--val", type=Path, help="held-out dataset (unseen eyes) to report metrics on")
    parser.add_argument("--seed", type=int, default=0, help="training seed")
    parser.add_argument("--steps", type=int, default=None, help="optimizer steps (default from TrainConfig)")
    parser.add_argument("--max-minutes", type=float, default=28.0, help="stop at this wall time (minutes)")
    parser.add_argument("--aux-weight", type=float, default=1.0, help="decoder MSE weight; 0 = no decoder")
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    parser.add_argument("--json", type=Path, help="write the training summary as JSON")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from rvc_bt.datasets.puncture import load_puncture_dataset
    from rvc_bt.puncture.training import TrainConfig, train_and_save

    if args.out.suffix != ".pt":
        raise UsageError(f"train puncture: --out must be a .pt file, got {args.out}")
    if not args.aux_weight >= 0 or not math.isfinite(args.aux_weight):
        raise UsageError(f"train puncture: --aux-weight must be a finite number >= 0, got {args.aux_weight}")
    positive_finite("--max-minutes", args.max_minutes)
    int_at_least("--threads", args.threads, 1)
    int_at_least("--seed", args.seed, 0)  # NumPy's seed sequence takes non-negative seeds only
    # checked before the data is read: an output that fails after the training would lose its summary
    writable_file("--out", args.out)
    if args.json:
        writable_file("--json", args.json)
    data = load_puncture_dataset(args.data)
    validation = load_puncture_dataset(args.val) if args.val else None
    kwargs = {"seed": args.seed, "max_minutes": args.max_minutes, "aux_weight": args.aux_weight,
              "threads": args.threads}
    if args.steps is not None:
        if args.steps < 1:
            raise UsageError(f"train puncture: --steps must be >= 1, got {args.steps}")
        kwargs["steps"] = args.steps
    config = TrainConfig(**kwargs)
    summary = train_and_save(data, args.out, config, validation, progress=not args.no_progress)
    done, resumed = summary["steps_done"], summary.get("resumed_from_step", 0)
    if not summary["weights_written"]:
        print(f"{args.out}: not written: stopped at the --max-minutes limit after {done} of {config.steps} steps; "
              f"{summary['checkpoint']} keeps them: run the same command again to resume")
        if args.json:
            write_summary("--json", args.json, summary)
        return 1
    steps = f"steps {resumed + 1}–{done} of {config.steps}" if resumed else f"{done} steps"
    print(f"{args.out}: {steps} in {summary['wall_s'] / 60:.1f} min, "
          f"loss {_num(summary['loss_first50'], '.3f')} → {_num(summary['loss_last50'], '.3f')}"
          + (" (this run)" if resumed else ""))
    if "validation" in summary:
        v = summary["validation"]
        auc = _num(v["roc_auc"], ".4f") if v["roc_auc"] is not None else "n/a (needs punctured and unpunctured frames)"
        print(f"held-out: AUC {auc}, missed {v['missed']}/{v['punctured_clips']}, false alarms "
              f"{v['false_alarms']}/{v['clips']}, delay median {_num(v['delay_frames'].get('median'), 'g')} frames")
    if args.json:
        write_summary("--json", args.json, summary)
    return 0


def _num(value: object, spec: str) -> str:
    """A number in `spec`, or "—" where there is none (no steps in this run, no delays measured)."""
    return format(value, spec) if isinstance(value, int | float) and math.isfinite(value) else "—"
