"""Keep the executive's resident memory flat over many trials: large buffers go back to the OS when freed.

glibc serves an allocation above its mmap threshold from a fresh mapping and unmaps it on free, but after
the first such free it raises the threshold to that size: from then on every 0.9 MB camera frame and its
copies come from the heap, which keeps what it once held. Over a 100-trial soak that is ~20 MiB more
resident memory for nothing. Fixing the threshold (as MALLOC_MMAP_THRESHOLD_ would at start) stops the
adjustment. Only the executive's process: the simulator allocates its frames at a rate where the extra
mappings would cost time.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

M_MMAP_THRESHOLD = -3  # glibc's mallopt parameter number (malloc.h)
MMAP_THRESHOLD_BYTES = 256 * 1024  # below a camera frame (0.9 MB), above the executive's small arrays
_done: list[bool] = []


def fix_mmap_threshold(threshold_bytes: int = MMAP_THRESHOLD_BYTES) -> bool:
    """Set glibc's mmap threshold once per process; whether it is set (False off glibc, or when refused)."""
    if _done:
        return _done[0]
    ok = False
    if sys.platform.startswith("linux"):
        name = ctypes.util.find_library("c")
        try:
            libc = ctypes.CDLL(name) if name else None
        except OSError:
            libc = None
        mallopt = getattr(libc, "mallopt", None)
        if mallopt is not None:
            ok = bool(mallopt(ctypes.c_int(M_MMAP_THRESHOLD), ctypes.c_int(threshold_bytes)))
    _done.append(ok)
    return ok
