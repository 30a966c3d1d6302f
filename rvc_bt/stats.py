"""Summary statistics in the shape every `--json` summary uses: median, mean, p95, p99, max (and n, min)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np


def summarize(values: Iterable[float]) -> dict[str, float | int | None]:
    """Return {n, min, median, mean, p95, p99, max} of the finite values (None fields when there are none)."""
    data = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=float)
    if data.size == 0:
        return {"n": 0, "min": None, "median": None, "mean": None, "p95": None, "p99": None, "max": None}
    return {
        "n": int(data.size),
        "min": float(data.min()),
        "median": float(np.median(data)),
        "mean": float(data.mean()),
        "p95": float(np.percentile(data, 95)),
        "p99": float(np.percentile(data, 99)),
        "max": float(data.max()),
    }
