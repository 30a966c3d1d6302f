"""The executive fixes glibc's mmap threshold, so freed camera frames go back to the OS instead of staying in
a heap that a small block allocated after them keeps from shrinking."""

from __future__ import annotations

import subprocess
import sys

import pytest

CHECK = r"""
import os, sys
import numpy as np
from rvc_bt.executive.heap import fix_mmap_threshold

def rss_mb():
    return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20

if sys.argv[1] == "fixed":
    assert fix_mmap_threshold() and fix_mmap_threshold()  # set once; the second call reports it
warm = np.ones((480, 640, 3), np.uint8)
del warm  # glibc's dynamic threshold rises to a frame's size on this free
base = rss_mb()
frames, pins = [], []
for _ in range(16):
    frames.append(np.ones((480, 640, 3), np.uint8))  # 16 frames, 14 MiB
    pins.append(np.ones(2000))  # a small block after each, kept
del frames
print(round(rss_mb() - base, 1))
"""


def _kept_mib(mode: str) -> float:
    proc = subprocess.run([sys.executable, "-c", CHECK, mode], capture_output=True, text=True, timeout=60,
                          check=False)
    assert proc.returncode == 0, proc.stderr
    return float(proc.stdout.strip())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt and /proc/self/statm")
def test_freed_frames_leave_the_process_with_the_threshold_fixed_and_stay_without() -> None:
    assert _kept_mib("dynamic") > 10.0  # glibc's default: the frames' memory stays resident
    assert _kept_mib("fixed") < 2.0  # the executive's setting: it is returned
