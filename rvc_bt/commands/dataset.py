"""`rvc-bt dataset puncture --out DIR --seed N --clips N`: render labelled puncture clips from the simulator."""

from __future__ import annotations

import argparse
from pathlib import Path

from rvc_bt.commands._arg_checks import int_at_least, writable_folder

NAME = "dataset"
HELP = "generate training data from the simulator (puncture clips)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("which", choices=("puncture",), help="which dataset")
    parser.add_argument("--out", type=Path, required=True, help="output directory (clips.npz + manifest.json)")
    parser.add_argument("--seed", type=int, default=1, help="dataset seed (eyes 1e6 + 1e4·seed + i)")
    parser.add_argument("--clips", type=int, default=420, help="number of clips (70%% insertions to puncture)")
    parser.add_argument("--crop-px", type=int, default=64, help="crop size around the tip, px")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from rvc_bt.datasets.puncture import generate_puncture_dataset

    int_at_least("--seed", args.seed, 0)  # eye seeds 1e6 + 1e4·seed + i: the simulator takes them >= 0
    writable_folder("--out", args.out)  # before the clips are rendered (minutes), not after
    manifest = generate_puncture_dataset(args.out, seed=args.seed, clips=args.clips, crop_px=args.crop_px,
                                         progress=not args.no_progress)
    counts = manifest["counts"]
    print(f"{args.out}: {manifest['clips']} clips, {manifest['frames']} frames, {counts['puncture']} punctures, "
          f"{counts['no_puncture_insertion']} insertions without puncture, {counts['contact_only']} contact-only; "
          f"sha256 {manifest['sha256']}")
    return 0
