"""`rvc-bt dataset puncture --out DIR --seed N --clips N`: render labelled puncture clips from the simulator.

Every value is checked before the first clip is rendered (minutes of work): the seed's range, the output
folder, the crop size. A `--crop-px` other than the network's input size is allowed (an experiment through
the Python API may train on it) but warned about up front, since `rvc-bt train puncture` refuses it only
after the whole dataset is made. While the progress bar is shown the simulated robot's info lines are
hidden: every clip is a fresh rig whose robot logs "robot owned" once, and each such line broke the bar
(`--no-progress` shows them).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import structlog

from rvc_bt.commands._arg_checks import writable_folder

NAME = "dataset"
HELP = "generate training data from the simulator (puncture clips)"
QUIET_WHILE_PROGRESS = "sim.robot"  # the component whose info lines break the progress bar


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("which", choices=("puncture",), help="which dataset")
    parser.add_argument("--out", type=Path, required=True, help="output directory (clips.npz + manifest.json)")
    parser.add_argument("--seed", type=int, default=1, help="dataset seed (eyes 1e6 + 1e4·seed + i)")
    parser.add_argument("--clips", type=int, default=420, help="number of clips (70%% insertions to puncture)")
    parser.add_argument("--crop-px", type=int, default=64,
                        help="crop size around the tip, 32..128 px (`train puncture` takes only 64)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from rvc_bt.datasets.puncture import check_crop_px, check_seed, generate_puncture_dataset

    check_seed("--seed", args.seed)  # eye seeds 1e6 + 1e4·seed + i: >= 0 for the simulator, int64 in the file
    writable_folder("--out", args.out)  # before the clips are rendered (minutes), not after
    check_crop_px("--crop-px", args.crop_px)
    _warn_if_untrainable(args.crop_px)
    progress = not args.no_progress
    with _without_info_lines(QUIET_WHILE_PROGRESS) if progress else contextlib.nullcontext():
        manifest = generate_puncture_dataset(args.out, seed=args.seed, clips=args.clips, crop_px=args.crop_px,
                                             progress=progress)
    counts = manifest["counts"]
    print(f"{args.out}: {manifest['clips']} clips, {manifest['frames']} frames, {counts['puncture']} punctures, "
          f"{counts['no_puncture_insertion']} insertions without puncture, {counts['contact_only']} contact-only; "
          f"sha256 {manifest['sha256']}")
    return 0


def _warn_if_untrainable(crop_px: int) -> None:
    """Say on stderr, before the work, that `rvc-bt train puncture` will refuse crops of `crop_px`."""
    from rvc_bt.puncture.model import ModelConfig

    expected = ModelConfig.crop_px
    if crop_px != expected:
        print(f"rvc-bt dataset: warning: --crop-px {crop_px}: `rvc-bt train puncture` trains only on "
              f"{expected} px crops (the network's input) and will refuse this dataset; other sizes serve "
              f"experiments through the Python API (a ModelConfig with that crop_px, a multiple of 32)",
              file=sys.stderr)


@contextlib.contextmanager
def _without_info_lines(component: str) -> Iterator[None]:
    """Drop `component`'s debug and info log lines while the block runs; its warnings and errors still print.

    The filter goes first in structlog's chain and the chain is put back afterwards: loggers are lazy
    proxies (rvc_bt.log.get_logger) that read the configuration at every call, so this reaches the
    simulator's logger although it was made at import.
    """
    saved = list(structlog.get_config()["processors"])

    def drop(_logger: Any, method_name: str, event_dict: Any) -> Any:
        if event_dict.get("component") == component and method_name in ("debug", "info"):
            raise structlog.DropEvent
        return event_dict

    structlog.configure(processors=[drop, *saved])
    try:
        yield
    finally:
        structlog.configure(processors=saved)
