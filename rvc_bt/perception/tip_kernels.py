"""Compiled inner loops of the tip tracker (numba): the edge model's least-squares scan and the bow trace.

Both were chains of small NumPy passes or Python loops over ~30 scalars per frame, where call overhead cost
more than the arithmetic, inside the frame-to-command path whose tail latency users measure. The maths is
the array code's (same error-function approximation, same closed-form 2×2 solve, same trace rules);
only the summation order differs (sequential instead of pairwise), a few ulps. Compiled on first use and
cached beside this file (`cache=True`).
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]

_INV_SQRT2 = 1.0 / math.sqrt(2.0)


@numba.njit(cache=True, nogil=True)
def _erf(x: float) -> float:
    """Error function (Abramowitz–Stegun 7.1.26, |error| < 1.5e-7): the tracker's edge model uses it."""
    a = abs(x)
    t = 1.0 / (1.0 + 0.3275911 * a)
    poly = t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429))))
    value = 1.0 - poly * math.exp(-a * a)
    return value if x > 0 else (-value if x < 0 else 0.0)


@numba.njit(cache=True, nogil=True)
def edge_residuals(s: Array, y: Array, s0: Array, sigmas: Array) -> tuple[Array, Array]:
    """Residual sum of squares (K, J) and coefficients (a, b) (K, J, 2) of the blurred tapering-edge model
    h(s) = c + (a + b·(s − s0))·Φ((s0 − s)/σ) for every end s0[k] and blur sigmas[j].

    The constant c is eliminated by centring (least squares with an intercept), which leaves a 2×2 system
    per pair, solved in closed form.
    """
    n, n_k, n_j = s.shape[0], s0.shape[0], sigmas.shape[0]
    resid = np.empty((n_k, n_j))
    coef = np.empty((n_k, n_j, 2))
    y_mean = 0.0
    for i in range(n):
        y_mean += y[i]
    y_mean /= n
    yc = y - y_mean
    yy = 0.0
    for i in range(n):
        yy += yc[i] * yc[i]
    phi = np.empty(n)
    ramp = np.empty(n)
    for k in range(n_k):
        for j in range(n_j):
            scale = _INV_SQRT2 / sigmas[j]
            phi_mean = 0.0
            ramp_mean = 0.0
            for i in range(n):
                p = 0.5 * (1.0 + _erf((s0[k] - s[i]) * scale))
                phi[i] = p
                ramp[i] = (s[i] - s0[k]) * p
                phi_mean += p
                ramp_mean += ramp[i]
            phi_mean /= n
            ramp_mean /= n
            g00, g01, g11, r0, r1 = 1e-9, 0.0, 1e-9, 0.0, 0.0
            for i in range(n):
                pc = phi[i] - phi_mean
                rc = ramp[i] - ramp_mean
                g00 += pc * pc
                g01 += pc * rc
                g11 += rc * rc
                r0 += pc * yc[i]
                r1 += rc * yc[i]
            det = g00 * g11 - g01 * g01
            a = (r0 * g11 - r1 * g01) / det
            b = (r1 * g00 - r0 * g01) / det
            resid[k, j] = yy - (a * r0 + b * r1)
            coef[k, j, 0] = a
            coef[k, j, 1] = b
    return resid, coef


@numba.njit(cache=True, nogil=True)
def trace_ridge(grid: NDArray[np.float32], edges: NDArray[np.float32], centre_row: int, window: int,
                half_level: float) -> tuple[Array, NDArray[np.float32], bool]:
    """Follow a ridge column by column through a (T, S) strip: (row per column, height over the edge
    level along the trace, whether it ran to the end).

    Each column's brightest row within `window` of the last row plus the running slope is refined by a
    parabola; while the ridge stands at least `half_level` over the column's edge level the trace follows
    it, past the end it goes on along the last slope. False when the window leaves the strip.
    """
    n_rows, n_cols = grid.shape
    rows = np.empty(n_cols)
    traced = np.empty(n_cols, np.float32)
    row, slope = float(centre_row), 0.0
    for j in range(n_cols):
        guess = int(round(row + slope))
        lo, hi = max(guess - window, 1), min(guess + window + 1, n_rows - 1)
        if hi <= lo:
            return rows, traced, False
        k = lo
        for r in range(lo + 1, hi):  # the first maximum, as max() over the rows
            if grid[r, j] > grid[k, j]:
                k = r
        a, b, c = float(grid[k - 1, j]), float(grid[k, j]), float(grid[k + 1, j])
        den = a - 2.0 * b + c
        sub = min(max(0.5 * (a - c) / den, -0.5), 0.5) if den < -1e-6 else 0.0
        if b - float(edges[j]) >= half_level:  # still on the needle: follow it
            new_row = k + sub
            slope = 0.5 * slope + 0.5 * (new_row - row) if j else 0.0
            row = new_row
        else:  # past the end: go on along the last direction
            row += slope
        rows[j] = row
        r0 = min(max(int(math.floor(row)), 0), n_rows - 2)
        f = row - r0
        traced[j] = (1.0 - f) * float(grid[r0, j]) + f * float(grid[r0 + 1, j]) - float(edges[j])
    return rows, traced, True


@numba.njit(cache=True, nogil=True)
def strip_maps(origin_px: Array, axis: Array, s_px: NDArray[np.float32],
               t_px: NDArray[np.float32]) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """Remap coordinates (T, S) of the points origin + s·axis + t·normal (normal = axis turned +90°):
    float64 sums rounded to float32, as the array expression gave."""
    n_t, n_s = t_px.shape[0], s_px.shape[0]
    map_x = np.empty((n_t, n_s), np.float32)
    map_y = np.empty((n_t, n_s), np.float32)
    ox, oy, ax, ay = origin_px[0], origin_px[1], axis[0], axis[1]
    for i in range(n_t):
        t = np.float64(t_px[i])
        for j in range(n_s):
            s = np.float64(s_px[j])
            map_x[i, j] = ox + s * ax + t * -ay
            map_y[i, j] = oy + s * ay + t * ax
    return map_x, map_y


@numba.njit(cache=True, nogil=True)
def column_medians(a: NDArray[np.float32]) -> NDArray[np.float32]:
    """Median of each column of a (R, C) array (the mean of the two middle values for even R), as
    np.median(a, axis=0) without its per-call overhead (~15 µs, several calls a frame)."""
    n_cols = a.shape[1]
    out = np.empty(n_cols, np.float32)
    for j in range(n_cols):
        out[j] = np.median(a[:, j])
    return out


@numba.njit(cache=True, nogil=True)
def median_of(a: NDArray[np.float32]) -> float:
    """Median of all of `a` (float32 arithmetic, as np.median), without np.median's per-call overhead."""
    return float(np.median(a))


@numba.njit(cache=True, nogil=True)
def ridge_centre_line(back: NDArray[np.float32], half_width_px: int, s_first: int) -> tuple[float, float, int]:
    """Least-squares line t = offset + slope·s through the ridge's sub-pixel peak row of each column of a
    (T, S) strip section (columns at s = s_first, s_first + 1, ...; rows at t = row − half_width_px).

    Columns whose brightest row is on the border are skipped; returns (offset, slope, columns used).
    """
    n_rows, n_cols = back.shape
    xs = np.empty(n_cols)
    ys = np.empty(n_cols)
    m = 0
    for j in range(n_cols):
        r = 0
        for i in range(1, n_rows):  # the first maximum, as np.argmax
            if back[i, j] > back[r, j]:
                r = i
        if r == 0 or r == n_rows - 1:
            continue
        left, centre, right = back[r - 1, j], back[r, j], back[r + 1, j]
        denom = left - np.float32(2.0) * centre + right
        sub = np.float32(0.5) * (left - right) / denom if abs(denom) > 1e-6 else np.float32(0.0)
        sub = min(max(sub, np.float32(-0.5)), np.float32(0.5))
        xs[m] = float(j + s_first)
        ys[m] = r + float(sub) - half_width_px
        m += 1
    if m == 0:
        return 0.0, 0.0, 0
    x_mean = xs[:m].mean()
    y_mean = ys[:m].mean()
    sxy, sxx = 0.0, 0.0
    for k in range(m):
        xc = xs[k] - x_mean
        sxy += xc * (ys[k] - y_mean)
        sxx += xc * xc
    slope = sxy / max(sxx, 1e-12)
    return y_mean - slope * x_mean, slope, m


_warm = False


def warm_up() -> None:
    """Load (or compile) every kernel now, once per process: the first call of each costs tens of ms,
    which belongs in set-up, before anything moves, not in the first frame of a trial."""
    global _warm
    if _warm:
        return
    grid = np.zeros((7, 9), np.float32)
    s = np.arange(12.0)
    edge_residuals(s, s.copy(), s[:2].copy(), np.array([1.0]))
    trace_ridge(grid, np.zeros(9, np.float32), 3, 2, 1.0)
    strip_maps(np.zeros(2), np.array([1.0, 0.0]), np.zeros(3, np.float32), np.zeros(2, np.float32))
    column_medians(grid)
    median_of(grid[0])
    median_of(grid)  # 2-D too: the noise estimate takes the median of a whole difference image
    ridge_centre_line(grid, 3, 0)
    _warm = True
