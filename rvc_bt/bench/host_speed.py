"""How fast this host runs right now, on two fixed workloads like the simulator's: a context for speed benches.

A shared or throttled machine moves `bench sim` by 2× between hours while the code stays the same. Timing
a fixed pure-Python loop (the simulator's physics, messages and glue) and a fixed full-frame OpenCV pass
(its sensor pass) beside each bench shows which of the two changed: compare these between runs and hosts.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

PYTHON_LOOP_ITERATIONS = 200_000
OPENCV_PASSES = 20
REPEATS = 5
FRAME_SHAPE = (480, 640, 3)  # the simulated microscope's frame


def _python_loop_ms() -> float:
    """One run of the fixed integer loop, in ms."""
    start = time.perf_counter()
    x = 1
    for i in range(PYTHON_LOOP_ITERATIONS):
        x = (x * 31 + i) & 0xFFFF
    elapsed = time.perf_counter() - start
    if x < 0:  # never: keeps the loop's result live
        raise AssertionError(x)
    return elapsed * 1e3


def _opencv_pass_ms(frame: np.ndarray, noise: np.ndarray, out: np.ndarray) -> float:
    """One run of OPENCV_PASSES saturating weighted sums over a full frame (the sensor pass), in ms."""
    start = time.perf_counter()
    for _ in range(OPENCV_PASSES):
        cv2.addWeighted(frame, 1.01, noise, 1.0, -128.0, dst=out)
    return (time.perf_counter() - start) * 1e3


def host_reference() -> dict[str, Any]:
    """Medians of REPEATS runs: `python_loop_ms` (PYTHON_LOOP_ITERATIONS iterations of an integer loop) and
    `opencv_frame_pass_ms` (one full-frame `cv2.addWeighted`, averaged over OPENCV_PASSES). Lower is faster;
    takes ~0.2 s."""
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, FRAME_SHAPE, dtype=np.uint8)
    noise = rng.integers(96, 160, FRAME_SHAPE, dtype=np.uint8)
    out = np.empty_like(frame)
    python_ms = statistics.median(_python_loop_ms() for _ in range(REPEATS))
    opencv_ms = statistics.median(_opencv_pass_ms(frame, noise, out) for _ in range(REPEATS)) / OPENCV_PASSES
    return {"python_loop_ms": round(python_ms, 2), "opencv_frame_pass_ms": round(opencv_ms, 4),
            "python_loop_iterations": PYTHON_LOOP_ITERATIONS, "frame_shape": list(FRAME_SHAPE)}


@dataclass(frozen=True)
class HostTicks:
    """The whole machine's CPU time so far from /proc/stat's `cpu` line, in clock ticks (all cores)."""

    total: int  # every column: user, nice, system, idle, iowait, irq, softirq, steal
    idle: int  # idle + iowait
    steal: int  # time the hypervisor ran something else while this VM wanted the CPU

    @classmethod
    def read(cls) -> HostTicks | None:
        """Now; None where /proc/stat is missing or unreadable (not Linux)."""
        try:
            with open("/proc/stat", encoding="ascii") as fh:
                first = fh.readline().split()
        except OSError:
            return None
        if len(first) < 9 or first[0] != "cpu":
            return None
        values = [int(v) for v in first[1:9]]
        return cls(total=sum(values), idle=values[3] + values[4], steal=values[7])


def host_shares(before: HostTicks | None, after: HostTicks | None, ticks_per_s: float,
                wall_s: float) -> dict[str, float | None]:
    """Between two readings: `steal_share`, the part of all CPU time the hypervisor took (a shared host
    busy with other machines), and `busy_cores`, the cores this machine's own processes kept busy."""
    if before is None or after is None or after.total <= before.total or wall_s <= 0:
        return {"steal_share": None, "busy_cores": None}
    total = after.total - before.total
    steal = after.steal - before.steal
    busy = total - (after.idle - before.idle) - steal
    return {"steal_share": steal / total, "busy_cores": busy / ticks_per_s / wall_s}
