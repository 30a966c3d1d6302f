"""Runnable demo of the microscope renderer: a scripted descent onto a goal vein, written as PNG frames.

    python -m sim.render_demo --seed 3 --out /tmp/render/demo

Frames: the home pose, over the goal, 200 µm above, touching, indenting the vein, and after the pop into
the lumen; plus the median render time. For looking at the simulator's pictures, not for evaluation.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import cv2
import numpy as np

from sim.render import MicroscopeRenderer, NeedleRenderState
from sim.robot_description import NeedleRobotSpec
from sim.scene import make_scene


def main(argv: list[str] | None = None) -> int:
    """Render the demo frames for one seed into a folder; returns 0."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("render_demo"))
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    scene = make_scene(args.seed)
    renderer = MicroscopeRenderer(scene)
    holder, elbow, tip = NeedleRobotSpec().home_points_m()
    u, v = scene.goal_candidates_px(1, np.random.default_rng(args.seed))[0]
    gx, gy, _ = scene.camera.unproject(np.array([u, v]))
    top_m, vein = scene.surface_height_m(gx, gy)
    steps: list[tuple[str, np.ndarray, bool, float]] = [
        ("0_home", tip, False, 0.0),
        ("1_over_goal", np.array([gx, gy, tip[2]]), False, 0.0),
        ("2_200um_above", np.array([gx, gy, top_m + 200e-6]), False, 0.0),
        ("3_touch", np.array([gx, gy, top_m]), False, 0.0),
        ("4_indent_60um", np.array([gx, gy, top_m - 60e-6]), False, 60e-6),
        ("5_in_lumen", np.array([gx, gy, top_m - 90e-6]), True, 20e-6),
    ]
    times = []
    for k, (name, tip_m, in_lumen, depth_m) in enumerate(steps):
        d = tip_m - tip
        indentation = (vein, gx, gy, depth_m) if depth_m > 0 and vein is not None else None
        state = NeedleRenderState(holder + d, elbow + d, tip + d, tip_in_lumen=in_lumen, indentation=indentation)
        t0 = time.perf_counter()
        frame = renderer.render(state, k)
        times.append(time.perf_counter() - t0)
        cv2.imwrite(str(args.out / f"seed{args.seed}_{name}.png"), frame)
    print(f"seed {args.seed}: goal ({u:.1f}, {v:.1f}) px on vein {vein}; "
          f"{len(steps)} frames in {args.out}; median render {np.median(times) * 1e3:.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
