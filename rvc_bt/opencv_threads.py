"""OpenCV on one thread in rvc-bt's processes: its pool's idle workers spin between our many small calls.

The renderer and the perception call OpenCV dozens of times a frame on small ROIs. With the default pool
(one worker per core) each call hands work to a worker that then spins waiting for the next one, which
burnt most of a core beside a 2-core simulator (measured: the simulator's CPU per simulated second −37 %,
`rvc-bt bench sim` +12 %, `rvc-bt bench trials --workers 2` 19 → 17 s; docs/sim.md). Set through
OpenCV's own OPENCV_FOR_THREADS_NUM, so child processes (the embedded simulator, trial workers) inherit
it; a user who sets that variable keeps their choice.
"""

from __future__ import annotations

import os
import sys

OPENCV_THREADS_ENV = "OPENCV_FOR_THREADS_NUM"  # read by OpenCV when it loads


def limit_opencv_threads(threads: int = 1) -> None:
    """Run OpenCV on `threads` threads in this process and its children, unless OPENCV_FOR_THREADS_NUM is
    set already. Call before OpenCV is imported; if it is loaded already, its pool is resized too."""
    if os.environ.get(OPENCV_THREADS_ENV, "").strip():
        return
    os.environ[OPENCV_THREADS_ENV] = str(threads)
    cv2 = sys.modules.get("cv2")
    if cv2 is not None:
        cv2.setNumThreads(threads)
