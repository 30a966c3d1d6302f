"""Compiled per-pixel loops of the microscope renderer (numba): tube rasterization, blur sigmas, shading, blending.

Each kernel replaces a chain of a dozen or more NumPy passes over a small ROI (~130 × 70 px), where NumPy's
per-call overhead cost more than the arithmetic. They keep NumPy's float32 operations in the same order, so
rasterization and the sigma law give the same bits as the array code they replaced; `exp` and `log2` come
from libm instead of NumPy's SIMD loops and may differ from those in the last bit. Compiled on first use and
cached beside this file (`cache=True`); `nogil` so a caller's other threads keep running meanwhile.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

F32 = NDArray[np.float32]

# Columns of the piece table `rasterize_tubes` reads: one row per TubePiece.
PIECE_COLUMNS = ("p0x", "p0y", "p1x", "p1y", "r0", "r1", "q0", "q1", "aux0", "aux1", "cap0", "cap1", "tone")

_ZERO = np.float32(0.0)
_HALF = np.float32(0.5)
_ONE = np.float32(1.0)


@numba.njit(cache=True, nogil=True)
def _clamp(x: np.float32, lo: np.float32, hi: np.float32) -> np.float32:
    """max then min, as np.maximum/np.minimum in place did (NaN handling aside)."""
    return min(max(x, lo), hi)


@numba.njit(cache=True, nogil=True)
def _law_sigma(q: np.float32, centre: np.float32, dead: np.float32, base_px: np.float32, per_unit_px: np.float32,
               cap_px: np.float32) -> np.float32:
    """BlurLaw: sigma = min(base + per_unit·max(|q − centre| − dead, 0), cap), in float32."""
    excess = max(abs(q - centre) - dead, _ZERO)
    return min(base_px + excess * per_unit_px, cap_px)


@numba.njit(cache=True, nogil=True)
def rasterize_tubes(pieces: NDArray[np.float64], x0: int, y0: int, w: int, h: int, reach_px: float,
                    q_fill: np.float32) -> tuple[F32, F32, F32, F32, F32, F32]:
    """Coverage, lateral, q, aux, tone and signed distance of the union of `pieces` over [y0:y0+h, x0:x0+w].

    `pieces` is an (n, 13) table in PIECE_COLUMNS order. Each piece is evaluated in its bounding box grown
    by `reach_px` + 1; the nearest piece (smallest signed distance) gives a pixel its attributes, coverage is
    the maximum over pieces, and pixels no piece reaches keep q = `q_fill`.
    """
    best_sd = np.full((h, w), np.inf, np.float32)
    coverage = np.zeros((h, w), np.float32)
    lateral = np.zeros((h, w), np.float32)
    q = np.full((h, w), q_fill, np.float32)
    aux = np.zeros((h, w), np.float32)
    tone = np.zeros((h, w), np.float32)
    grow = reach_px + 1.0
    first = True
    for k in range(pieces.shape[0]):
        p0x, p0y, p1x, p1y = pieces[k, 0], pieces[k, 1], pieces[k, 2], pieces[k, 3]
        r0, r1 = pieces[k, 4], pieces[k, 5]
        cap0, cap1 = pieces[k, 10] != 0.0, pieces[k, 11] != 0.0
        bx0 = min(p0x - r0, p1x - r1, p0x + r0, p1x + r1) - grow
        bx1 = max(p0x - r0, p1x - r1, p0x + r0, p1x + r1) + grow
        by0 = min(p0y - r0, p1y - r1, p0y + r0, p1y + r1) - grow
        by1 = max(p0y - r0, p1y - r1, p0y + r0, p1y + r1) + grow
        cx0, cy0 = max(math.floor(bx0) - x0, 0), max(math.floor(by0) - y0, 0)
        cx1, cy1 = min(math.ceil(bx1) - x0 + 1, w), min(math.ceil(by1) - y0 + 1, h)
        if cx1 <= cx0 or cy1 <= cy0:
            continue
        dx, dy = p1x - p0x, p1y - p0y
        length = max(math.hypot(dx, dy), 1e-3)
        ux, uy = dx / length, dy / length
        ux32, uy32, nuy32 = np.float32(ux), np.float32(uy), np.float32(-uy)
        inv_len, len32, len_half = np.float32(1.0 / length), np.float32(length), np.float32(length + 0.5)
        dr, r032 = np.float32(r1 - r0), np.float32(r0)
        dq, q032 = np.float32(pieces[k, 7] - pieces[k, 6]), np.float32(pieces[k, 6])
        da, a032 = np.float32(pieces[k, 9] - pieces[k, 8]), np.float32(pieces[k, 8])
        tn = np.float32(pieces[k, 12])
        p0x32, p0y32 = np.float32(p0x), np.float32(p0y)
        for j in range(cy0, cy1):
            ay = np.float32(y0 + j) - p0y32
            for i in range(cx0, cx1):
                ax = np.float32(x0 + i) - p0x32
                along = ax * ux32 + ay * uy32
                lat = ax * nuy32 + ay * ux32
                t = _clamp(along * inv_len, _ZERO, _ONE)
                r = t * dr + r032
                # Distance to the axis, or to a capped end beyond it; an uncapped end is cut flat below.
                if cap0 or cap1:
                    clipped = max(along, _ZERO) if cap0 else along
                    if cap1:
                        clipped = min(clipped, len32)
                    excess = along - clipped
                    dist = np.float32(math.sqrt(lat * lat + excess * excess))
                else:
                    dist = np.float32(math.sqrt(lat * lat))
                cov = _clamp(r - dist + _HALF, _ZERO, _ONE)
                if not cap0:
                    cov = cov * _clamp(along + _HALF, _ZERO, _ONE)
                if not cap1:
                    cov = cov * _clamp(len_half - along, _ZERO, _ONE)
                sd = dist - r
                if first or sd < best_sd[j, i]:
                    best_sd[j, i] = sd
                    lateral[j, i] = _clamp(lat / max(r, _HALF), np.float32(-1.0), _ONE)
                    q[j, i] = t * dq + q032
                    aux[j, i] = t * da + a032
                    tone[j, i] = tn
                coverage[j, i] = cov if first else max(coverage[j, i], cov)
        first = False
    return coverage, lateral, q, aux, tone, best_sd


@numba.njit(cache=True, nogil=True)
def band_sigma(q: F32, base_px: float, per_unit_px: float, centre: float, dead: float, cap_px: float,
               factor: int, fade_lo_px: float, fade_hi_px: float) -> tuple[F32, F32]:
    """Per pixel: the blur sigma to apply at this band's resolution, and the band's cross-fade weight.

    sigma = min(base + per_unit·max(|q − centre| − dead, 0), cap); the full-resolution band (factor 1) weighs
    1 below fade_lo, 0 above fade_hi, and blurs by sigma; a 1/factor band weighs the rest and blurs by what
    is left after its bilinear upsampling (≈ 0.5·factor px), in its own pixels.
    """
    h, w = q.shape
    blur = np.empty((h, w), np.float32)
    weight = np.empty((h, w), np.float32)
    c32, d32, b32, p32, cap32 = (np.float32(centre), np.float32(dead), np.float32(base_px),
                                 np.float32(per_unit_px), np.float32(cap_px))
    fade_hi32, fade_span32 = np.float32(fade_hi_px), np.float32(fade_hi_px - fade_lo_px)
    upsample32, f32 = np.float32(0.25 * factor * factor), np.float32(factor)
    for j in range(h):
        for i in range(w):
            sigma = _law_sigma(q[j, i], c32, d32, b32, p32, cap32)
            sharp = _clamp((fade_hi32 - sigma) / fade_span32, _ZERO, _ONE)
            if factor == 1:
                blur[j, i], weight[j, i] = sigma, sharp
            else:
                blur[j, i] = np.float32(math.sqrt(max(sigma * sigma - upsample32, _ZERO))) / f32
                weight[j, i] = _ONE - sharp
    return blur, weight


@numba.njit(cache=True, nogil=True)
def shade_needle(coverage: F32, lateral: F32, tone: F32, tip_dist_m: F32, weight: F32, brightness: float,
                 metal_bgr: F32, in_lumen: bool, lumen_hidden_m: float, blood_bgr: F32) -> F32:
    """Premultiplied BGRA (grey levels) of the metal needle, times the band weight.

    A cylinder lit from the objective: body ∝ 0.42 + 0.58·cos(angle across it), a specular streak left of the
    axis, darker where the piece is steep (tone). In the lumen the part within `lumen_hidden_m` of the tip
    turns to blood colour and fades (soft 10 µm transition).
    """
    h, w = coverage.shape
    out = np.empty((h, w, 4), np.float32)
    bright32, hidden_m32, hidden_ramp = np.float32(brightness), np.float32(lumen_hidden_m), np.float32(10e-6)
    for j in range(h):
        for i in range(w):
            lat = lateral[j, i]
            body = np.float32(0.42) + np.float32(0.58) * np.float32(math.sqrt(max(_ONE - lat * lat, _ZERO)))
            s = (lat + np.float32(0.3)) / np.float32(0.22)
            spec = np.float32(np.exp(-(s * s)))
            grey = (np.float32(150.0) * body * tone[j, i] + np.float32(95.0) * spec) * bright32
            alpha = coverage[j, i]
            wt = weight[j, i]
            if in_lumen:
                hidden = _clamp((hidden_m32 - tip_dist_m[j, i]) / hidden_ramp, _ZERO, _ONE)
                for c in range(3):
                    colour = grey * metal_bgr[c]
                    colour = colour + hidden * (blood_bgr[c] - colour) * np.float32(0.85)
                    out[j, i, c] = colour * (alpha * (_ONE - np.float32(0.7) * hidden)) * wt
                alpha = alpha * (_ONE - np.float32(0.7) * hidden)
            else:
                for c in range(3):
                    out[j, i, c] = grey * metal_bgr[c] * alpha * wt
            out[j, i, 3] = alpha * np.float32(255.0) * wt
    return out


@numba.njit(cache=True, nogil=True)
def shade_shadow(coverage: F32, strength: F32, weight: F32) -> F32:
    """The shadow's darkening in grey levels (coverage × strength × 255), times the band weight: (h, w, 1)."""
    h, w = coverage.shape
    out = np.empty((h, w, 1), np.float32)
    for j in range(h):
        for i in range(w):
            out[j, i, 0] = coverage[j, i] * strength[j, i] * np.float32(255.0) * weight[j, i]
    return out


@numba.njit(cache=True, nogil=True)
def blur_levels(sigma_px: F32, n_levels: int) -> tuple[F32, int, int, NDArray[np.int64]]:
    """Continuous index of each pixel's sigma into a blur stack of `n_levels` (linear below 1 px, log2
    above, clamped), the lowest and highest stack level any pixel draws on, and per level the box
    (row0, row1, col0, col1; ends exclusive, row1 = 0 when empty) of the pixels that draw on it.

    The boxes come from one bit per level and row and per level and column (a pixel sets the bits of the
    one or two levels it draws on), so the per-pixel work is two ORs, not eight min/max on the box table.
    """
    h, w = sigma_px.shape
    top = np.float32(n_levels - 1.0)
    level = np.empty((h, w), np.float32)
    column_bits = np.zeros(w, np.int64)
    boxes = np.zeros((n_levels, 4), np.int64)
    boxes[:, 0], boxes[:, 2] = h, w
    lo, hi = top, _ZERO
    for j in range(h):
        row_bits = 0
        for i in range(w):
            s = sigma_px[j, i]
            # float32(log2 in double) equals NumPy's float32 log2 here, and is ~2× faster than np.log2
            x = max(s, _ZERO) if s < _ONE else min(_ONE + np.float32(math.log2(s)), top)
            level[j, i] = x
            lo, hi = min(lo, x), max(hi, x)
            k0 = int(x)  # x >= 0: weight 1 − (x − k0) > 0 on level k0, x − k0 on k0 + 1 when above it
            bits = (3 << k0) if x > k0 else (1 << k0)
            row_bits |= bits
            column_bits[i] |= bits
        for k in range(n_levels):
            if row_bits >> k & 1:
                boxes[k, 0], boxes[k, 1] = min(boxes[k, 0], j), j + 1
    for i in range(w):
        for k in range(n_levels):
            if column_bits[i] >> k & 1:
                boxes[k, 2], boxes[k, 3] = min(boxes[k, 2], i), i + 1
    return level, math.floor(lo), math.ceil(hi), boxes


@numba.njit(cache=True, nogil=True)
def accumulate_level(out: F32, blurred: F32, level: F32, k: int) -> None:
    """out += blurred × max(1 − |level − k|, 0): a pixel's two nearest stack levels, linearly."""
    h, w, c = out.shape
    k32 = np.float32(k)
    for j in range(h):
        for i in range(w):
            wt = _clamp(_ONE - abs(level[j, i] - k32), _ZERO, _ONE)
            if wt > _ZERO:
                for ch in range(c):
                    out[j, i, ch] += blurred[j, i, ch] * wt



@numba.njit(cache=True, nogil=True)
def _reach(sigma_px: float, base_px: float, per_unit_px: float, dead: float, cap_px: float) -> float:
    """Largest |q − centre| whose sigma stays at or below sigma_px (the inverse of BlurLaw's sigma)."""
    if sigma_px < base_px:
        return -1.0
    if sigma_px >= cap_px:
        return math.inf
    return dead + (sigma_px - base_px) / max(per_unit_px, 1e-30)


@numba.njit(cache=True, nogil=True)
def _inside(a: float, b: float, reach: float) -> tuple[bool, float, float]:
    """The t-interval of a piece whose |q(t) − centre| <= reach, q − centre going a → b: (found, t0, t1)."""
    if reach < 0.0:
        return False, 0.0, 0.0
    if abs(b - a) < 1e-15:
        return abs(a) <= reach, 0.0, 1.0
    u, v = (-reach - a) / (b - a), (reach - a) / (b - a)
    t0, t1 = max(min(u, v), 0.0), min(max(u, v), 1.0)
    return t1 > t0, t0, t1


@numba.njit(cache=True, nogil=True)
def _cut(row: NDArray[np.float64], t0: float, t1: float, out: NDArray[np.float64]) -> None:
    """out = the part of piece `row` between parameters t0 < t1; a cut end loses its round cap (sub_piece)."""
    for c0, c1 in ((0, 2), (1, 3), (4, 5), (6, 7), (8, 9)):
        a, b = row[c0], row[c1]
        out[c0], out[c1] = a + t0 * (b - a), a + t1 * (b - a)
    out[10] = 1.0 if row[10] != 0.0 and t0 <= 0.0 else 0.0
    out[11] = 1.0 if row[11] != 0.0 and t1 >= 1.0 else 0.0
    out[12] = row[12]


@numba.njit(cache=True, nogil=True)
def clip_span(p0x: float, p0y: float, p1x: float, p1y: float, lo_x: float, lo_y: float, hi_x: float,
              hi_y: float) -> tuple[bool, float, float]:
    """Liang–Barsky: (inside, t0, t1), the parameter range of p0→p1 inside the box lo..hi."""
    t0, t1 = 0.0, 1.0
    for axis in range(2):
        a, d = (p0x, p1x - p0x) if axis == 0 else (p0y, p1y - p0y)
        lo, hi = (lo_x, hi_x) if axis == 0 else (lo_y, hi_y)
        for side in range(2):
            p, q = (-d, a - lo) if side == 0 else (d, hi - a)
            if abs(p) < 1e-12:
                if q < 0:
                    return False, 0.0, 0.0
                continue
            r = q / p
            if p < 0:
                t0 = max(t0, r)
            else:
                t1 = min(t1, r)
            if t0 > t1:
                return False, 0.0, 0.0
    return True, t0, t1


@numba.njit(cache=True, nogil=True)
def band_table(pieces: NDArray[np.float64], base_px: float, per_unit_px: float, centre: float, dead: float,
               cap_px: float, lo_px: float, hi_px: float, factor: int, lo_x: float, lo_y: float, hi_x: float,
               hi_y: float, align: int) -> tuple[NDArray[np.float64], int, int, int, int, float, np.float32]:
    """One band of `render_bands`: the parts of `pieces` (PIECE_COLUMNS table) whose blur sigma lies in
    [lo_px, hi_px] and whose axis is in view, scaled to the band's 1/factor pixels, with the band's ROI.

    Returns (table, x0, y0, w, h, reach_px, q_fill): the ROI is the band's pieces grown by their radius and
    3 sigma + 2 px (`reach_px`), its size a multiple of `align`; `q_fill` the largest q (rasterize's fill). The
    table has no rows when nothing of the band is visible. Same float64 operations as the Python it replaced.
    """
    n = pieces.shape[0]
    out = np.empty((n, 13), np.float64)
    row = np.empty(13, np.float64)
    m = 0
    reach_hi = _reach(hi_px, base_px, per_unit_px, dead, cap_px)
    reach_lo = _reach(lo_px, base_px, per_unit_px, dead, cap_px)
    q_far, far = 0.0, -1.0
    for k in range(n):
        pc = pieces[k]
        a, b = pc[6] - centre, pc[7] - centre
        found, t0, t1 = _inside(a, b, reach_hi)
        if not found:
            continue
        if lo_px > base_px:
            has_lower, l0, l1 = _inside(a, b, reach_lo)
            if has_lower:
                if l0 <= t0 + 1e-9 and l1 >= t1 - 1e-9:
                    continue  # all of it is sharper than the band
                if l0 <= t0 + 1e-9:
                    t0 = max(t0, l1)
                elif l1 >= t1 - 1e-9:
                    t1 = min(t1, l0)
        if t1 <= t0:
            continue
        if t0 == 0.0 and t1 == 1.0:
            row[:] = pc
        else:
            _cut(pc, t0, t1, row)
        inside, s0, s1 = clip_span(row[0], row[1], row[2], row[3], lo_x, lo_y, hi_x, hi_y)
        if not inside or s1 <= s0:
            continue
        dst = out[m]
        if s0 == 0.0 and s1 == 1.0:
            dst[:] = row
        else:
            _cut(row, s0, s1, dst)
        for q in (dst[6], dst[7]):  # the farthest q from focus gives the band's largest sigma (first on ties)
            if abs(q - centre) > far:
                q_far, far = q, abs(q - centre)
        m += 1
    table = out[:m]
    if m == 0:
        return table, 0, 0, 0, 0, 0.0, np.float32(0.0)
    f = float(factor)
    q_fill = -math.inf
    for k in range(m):
        t = table[k]
        t[0], t[1] = (t[0] + 0.5) / f - 0.5, (t[1] + 0.5) / f - 0.5
        t[2], t[3] = (t[2] + 0.5) / f - 0.5, (t[3] + 0.5) / f - 0.5
        t[4], t[5] = t[4] / f, t[5] / f
        q_fill = max(q_fill, max(t[6], t[7]))
    sigma_far = _law_sigma(np.float32(q_far), np.float32(centre), np.float32(dead), np.float32(base_px),
                           np.float32(per_unit_px), np.float32(cap_px))
    sigma_max = min(float(sigma_far), hi_px)
    reach = 3.0 * sigma_max / f + 2.0
    x_lo, y_lo, x_hi, y_hi = math.inf, math.inf, -math.inf, -math.inf
    for k in range(m):
        t = table[k]
        for x in (t[0] - t[4], t[2] - t[5], t[0] + t[4], t[2] + t[5]):
            x_lo, x_hi = min(x_lo, x), max(x_hi, x)
        for y in (t[1] - t[4], t[3] - t[5], t[1] + t[4], t[3] + t[5]):
            y_lo, y_hi = min(y_lo, y), max(y_hi, y)
    x0, y0 = math.floor(x_lo - reach), math.floor(y_lo - reach)
    w = -(-(math.ceil(x_hi + reach) - x0 + 1) // align) * align
    h = -(-(math.ceil(y_hi + reach) - y0 + 1) // align) * align
    return table, x0, y0, w, h, reach, np.float32(q_fill)


@numba.njit(cache=True, nogil=True)
def visible_box(layer: F32, threshold: float) -> tuple[int, int, int, int]:
    """(row0, row1, col0, col1), ends exclusive, of the pixels whose last channel exceeds `threshold`;
    row1 == 0 when there are none (cv2.boundingRect of that mask, without building the mask)."""
    h, w, c = layer.shape
    t32 = np.float32(threshold)
    r0, r1, c0, c1 = h, 0, w, 0
    for j in range(h):
        for i in range(w):
            if layer[j, i, c - 1] > t32:
                r0, r1 = min(r0, j), max(r1, j + 1)
                c0, c1 = min(c0, i), max(c1, i + 1)
    return r0, r1, c0, c1

