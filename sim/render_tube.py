"""Rasterize tapered tubes (the needle and its shadow) into a small ROI, and blur them with a per-pixel sigma.

A tube is a chain of `TubePiece`s in image pixels. `rasterize` gives, per ROI pixel, the antialiased
coverage of the union, the signed lateral position across the nearest piece (−1…1, for shading) and the
linearly interpolated per-piece scalars (height, distance from the tip). `blur_variable` blurs a layer
with a sigma that varies per pixel by blending a small stack of uniformly blurred copies; big sigmas are
blurred at reduced resolution so a strongly defocused shaft stays cheap.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from sim.render_kernels import accumulate_level, band_sigma, blur_levels, rasterize_tubes

F32 = NDArray[np.float32]
U8 = NDArray[np.uint8]
STACK_SIGMAS_PX = (0.0, 1.0, 2.0, 4.0, 8.0, 16.0)


@dataclass(frozen=True)
class TubePiece:
    """One straight, linearly tapered piece from p0 to p1 (pixels); q and aux interpolate along it.

    q drives the blur (height above focus or above the retina); aux is a free scalar (the needle carries
    the distance from its tip, the shadow its strength).
    """

    p0: tuple[float, float]
    p1: tuple[float, float]
    r0: float
    r1: float
    q0: float = 0.0
    q1: float = 0.0
    aux0: float = 0.0
    aux1: float = 0.0
    cap0: bool = True
    cap1: bool = True
    tone: float = 1.0


@dataclass
class TubeRaster:
    """Per-pixel results of `rasterize` over one ROI (all (h, w) float32 except `piece`)."""

    coverage: F32
    lateral: F32
    q: F32
    aux: F32
    tone: F32
    signed_dist: F32


def clip_segment(p0: tuple[float, float] | NDArray[np.float64], p1: tuple[float, float] | NDArray[np.float64],
                 lo: tuple[float, float], hi: tuple[float, float]) -> tuple[float, float] | None:
    """Liang–Barsky: the parameter range [t0, t1] of p0→p1 inside the box lo..hi, or None if outside."""
    t0, t1 = 0.0, 1.0
    for axis in (0, 1):
        a, d = float(p0[axis]), float(p1[axis]) - float(p0[axis])
        for p, q in ((-d, a - lo[axis]), (d, hi[axis] - a)):
            if abs(p) < 1e-12:
                if q < 0:
                    return None
                continue
            r = q / p
            if p < 0:
                t0 = max(t0, r)
            else:
                t1 = min(t1, r)
            if t0 > t1:
                return None
    return t0, t1


def sub_piece(pc: TubePiece, t0: float, t1: float) -> TubePiece:
    """The part of a piece between parameters t0 < t1; cut ends lose their round cap."""
    def lerp(a: float, b: float, t: float) -> float:
        return a + t * (b - a)
    return TubePiece(
        (lerp(pc.p0[0], pc.p1[0], t0), lerp(pc.p0[1], pc.p1[1], t0)),
        (lerp(pc.p0[0], pc.p1[0], t1), lerp(pc.p0[1], pc.p1[1], t1)),
        lerp(pc.r0, pc.r1, t0), lerp(pc.r0, pc.r1, t1), lerp(pc.q0, pc.q1, t0), lerp(pc.q0, pc.q1, t1),
        lerp(pc.aux0, pc.aux1, t0), lerp(pc.aux0, pc.aux1, t1),
        cap0=pc.cap0 and t0 <= 0.0, cap1=pc.cap1 and t1 >= 1.0, tone=pc.tone)


def clip_piece(pc: TubePiece, lo: tuple[float, float], hi: tuple[float, float]) -> TubePiece | None:
    """The part of a piece whose axis lies inside the box lo..hi, or None."""
    span = clip_segment(pc.p0, pc.p1, lo, hi)
    if span is None or span[1] <= span[0]:
        return None
    return pc if span == (0.0, 1.0) else sub_piece(pc, *span)


@dataclass(frozen=True)
class BlurLaw:
    """sigma(q) = min(base + per_unit·max(|q − centre| − dead, 0), cap), in pixels."""

    base_px: float
    per_unit_px: float
    centre: float = 0.0
    dead: float = 0.0
    cap_px: float = 16.0

    def sigma(self, q: NDArray[np.floating] | float) -> NDArray[np.float32]:
        """Blur sigma (px) at scalar value(s) q."""
        excess = np.maximum(np.abs(np.asarray(q, np.float32) - np.float32(self.centre)) - np.float32(self.dead), 0)
        return np.minimum(np.float32(self.base_px) + excess * np.float32(self.per_unit_px),
                          np.float32(self.cap_px)).astype(np.float32)

    def q_reach(self, sigma_px: float) -> float:
        """Largest |q − centre| whose sigma stays at or below sigma_px."""
        if sigma_px < self.base_px:
            return -1.0
        if sigma_px >= self.cap_px:
            return math.inf
        return self.dead + (sigma_px - self.base_px) / max(self.per_unit_px, 1e-30)


def band_piece(pc: TubePiece, law: BlurLaw, lo_px: float, hi_px: float) -> TubePiece | None:
    """The part of a piece whose sigma lies in [lo_px, hi_px] (its hull when that is two pieces), or None."""
    def inside(reach: float) -> tuple[float, float] | None:
        """t-interval where |q(t) − centre| <= reach."""
        a, b = pc.q0 - law.centre, pc.q1 - law.centre
        if reach < 0:
            return None
        if abs(b - a) < 1e-15:
            return (0.0, 1.0) if abs(a) <= reach else None
        t_lo, t_hi = sorted(((-reach - a) / (b - a), (reach - a) / (b - a)))
        t0, t1 = max(t_lo, 0.0), min(t_hi, 1.0)
        return (t0, t1) if t1 > t0 else None
    upper = inside(law.q_reach(hi_px))
    if upper is None:
        return None
    lower = inside(law.q_reach(lo_px)) if lo_px > law.base_px else None
    t0, t1 = upper
    if lower is not None and lower[0] <= t0 + 1e-9 and lower[1] >= t1 - 1e-9:
        return None  # all of it is sharper than the band
    if lower is not None:  # drop a sharper end the band does not need
        if lower[0] <= t0 + 1e-9:
            t0 = max(t0, lower[1])
        elif lower[1] >= t1 - 1e-9:
            t1 = min(t1, lower[0])
    if t1 <= t0:
        return None
    return pc if (t0, t1) == (0.0, 1.0) else sub_piece(pc, t0, t1)


def pieces_bbox(pieces: list[TubePiece], margin_px: float) -> tuple[float, float, float, float]:
    """(x_min, y_min, x_max, y_max) of the pieces grown by their radius plus `margin_px`."""
    xs = [c for pc in pieces for c in (pc.p0[0] - pc.r0, pc.p1[0] - pc.r1, pc.p0[0] + pc.r0, pc.p1[0] + pc.r1)]
    ys = [c for pc in pieces for c in (pc.p0[1] - pc.r0, pc.p1[1] - pc.r1, pc.p0[1] + pc.r0, pc.p1[1] + pc.r1)]
    return min(xs) - margin_px, min(ys) - margin_px, max(xs) + margin_px, max(ys) + margin_px


def piece_table(pieces: list[TubePiece]) -> NDArray[np.float64]:
    """The (n, 13) float64 table of `pieces` that the compiled rasterizer reads (PIECE_COLUMNS order)."""
    return np.array([(pc.p0[0], pc.p0[1], pc.p1[0], pc.p1[1], pc.r0, pc.r1, pc.q0, pc.q1, pc.aux0, pc.aux1,
                      float(pc.cap0), float(pc.cap1), pc.tone) for pc in pieces], np.float64).reshape(-1, 13)


def rasterize(pieces: list[TubePiece], x0: int, y0: int, w: int, h: int, reach_px: float = 1e9) -> TubeRaster:
    """Coverage and interpolated attributes of the union of `pieces` over the ROI [y0:y0+h, x0:x0+w].

    Each piece is evaluated only within `reach_px` of its surface; pixels farther from every piece get
    the largest q of all pieces (they only matter as blur halos, which are empty that far out).
    """
    q_fill = np.float32(max(max(pc.q0, pc.q1) for pc in pieces))
    return TubeRaster(*rasterize_tubes(piece_table(pieces), int(x0), int(y0), int(w), int(h), float(reach_px),
                                       q_fill))


def _blur_uniform(layer: F32, sigma_px: float) -> F32:
    """Gaussian blur; sigmas above 2 px run on a downsampled copy."""
    if sigma_px <= 0.0:
        return layer
    if sigma_px <= 2.0:
        return np.asarray(cv2.GaussianBlur(layer, (0, 0), sigma_px), np.float32).reshape(layer.shape)
    f = min(2 ** math.floor(math.log2(sigma_px / 1.5)), 8)
    h, w = layer.shape[:2]
    if h % f or w % f:  # pad to a multiple of f so down- and up-sampling stay aligned
        padded = np.zeros((-(-h // f) * f, -(-w // f) * f, *layer.shape[2:]), np.float32)
        padded[:h, :w] = layer
        return _blur_uniform(padded, sigma_px)[:h, :w]
    small = cv2.resize(layer, (w // f, h // f), interpolation=cv2.INTER_AREA)
    s_small = math.sqrt(max(sigma_px * sigma_px - 0.25 * f * f, 0.25)) / f
    small = cv2.GaussianBlur(small, (0, 0), s_small)
    big = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    return np.asarray(big, np.float32).reshape(layer.shape)


def blur_variable(layer: F32, sigma_px: F32) -> F32:
    """Blur a (h, w, c) layer so each pixel sees about its own sigma: a blend of its two nearest stack levels."""
    level, lo, hi = blur_levels(np.ascontiguousarray(sigma_px, np.float32), len(STACK_SIGMAS_PX))
    out = np.zeros_like(layer)
    for k in range(lo, hi + 1):  # a level no pixel draws on adds exactly zero
        accumulate_level(out, np.ascontiguousarray(_blur_uniform(layer, STACK_SIGMAS_PX[k])), level, k)
    return out


# (raster, band weight) -> premultiplied (h, w, c) layer already multiplied by the weight
Shader = Callable[[TubeRaster, F32], F32]
# (downscale factor, lowest sigma, highest sigma) of each band; neighbours cross-fade over FADE_PX.
BANDS = ((1, 0.0, 3.0), (4, 2.0, 1e9))
FADE_PX = (2.0, 3.0)
ROI_ALIGN = 2  # _blur_uniform pads odd sizes itself; even sizes avoid that copy


def render_bands(pieces: list[TubePiece], law: BlurLaw, shader: Shader,
                 view_lo: tuple[float, float], view_hi: tuple[float, float]) -> tuple[U8, int, int] | None:
    """Render the tube as one full-resolution uint8 layer (layer, x0, y0): sharp parts at full res, blurry at 1/4.

    The shader turns a raster and the band's cross-fade weight into a premultiplied (h, w, c) layer; that is
    blurred per pixel by `law`, and the bands' layers are summed (exact for a cross-fade) before anyone
    composites them. None when nothing of the tube is visible.
    """
    layers = _band_layers(pieces, law, shader, view_lo, view_hi)
    if len(layers) <= 1:
        return layers[0] if layers else None
    x0 = min(x for _, x, _ in layers)
    y0 = min(y for _, _, y in layers)
    x1 = max(x + layer.shape[1] for layer, x, _ in layers)
    y1 = max(y + layer.shape[0] for layer, _, y in layers)
    total = np.zeros((y1 - y0, x1 - x0, layers[0][0].shape[2]), np.uint8)
    for layer, x, y in layers:
        view = total[y - y0:y - y0 + layer.shape[0], x - x0:x - x0 + layer.shape[1]]
        view[...] = np.asarray(cv2.add(view, layer), np.uint8).reshape(view.shape)
    return total, x0, y0


def _band_layers(pieces: list[TubePiece], law: BlurLaw, shader: Shader, view_lo: tuple[float, float],
                 view_hi: tuple[float, float]) -> list[tuple[U8, int, int]]:
    """The per-band full-resolution layers of `render_bands`, not yet summed."""
    out: list[tuple[U8, int, int]] = []
    for factor, lo, hi in BANDS:
        band = [b for pc in pieces if (b := band_piece(pc, law, lo, hi)) is not None]
        band = [c for pc in band if (c := clip_piece(pc, view_lo, view_hi)) is not None]
        if not band:
            continue
        f = float(factor)
        scaled = [TubePiece(((pc.p0[0] + 0.5) / f - 0.5, (pc.p0[1] + 0.5) / f - 0.5),
                            ((pc.p1[0] + 0.5) / f - 0.5, (pc.p1[1] + 0.5) / f - 0.5),
                            pc.r0 / f, pc.r1 / f, pc.q0, pc.q1, pc.aux0, pc.aux1, pc.cap0, pc.cap1, pc.tone)
                  for pc in band]
        # sigma grows with |q − centre|, so the farthest q gives the band's largest sigma
        q_far = max((q for pc in band for q in (pc.q0, pc.q1)), key=lambda q: abs(q - law.centre))
        sigma_max = min(float(law.sigma(q_far)), hi)
        x_lo, y_lo, x_hi, y_hi = pieces_bbox(scaled, 3.0 * sigma_max / f + 2.0)
        x0, y0 = math.floor(x_lo), math.floor(y_lo)
        w = -(-(math.ceil(x_hi) - x0 + 1) // ROI_ALIGN) * ROI_ALIGN
        h = -(-(math.ceil(y_hi) - y0 + 1) // ROI_ALIGN) * ROI_ALIGN
        ras = rasterize(scaled, x0, y0, w, h, reach_px=3.0 * sigma_max / f + 2.0)
        # Rasterizing at 1/f and upsampling bilinearly already blurs by about 0.5·f px: band_sigma takes it off.
        blur_sigma, weight = band_sigma(ras.q, law.base_px, law.per_unit_px, law.centre, law.dead, law.cap_px,
                                        factor, FADE_PX[0], FADE_PX[1])
        layer = blur_variable(shader(ras, weight), blur_sigma)
        cropped = _crop_visible(layer, pad=1 if factor > 1 else 0)
        if cropped is None:
            continue
        layer, cy, cx = cropped
        x0, y0 = x0 + cx, y0 + cy
        # uint8 from here on: OpenCV's fixed-point resize and saturating add are several times faster.
        lh, lw, nc = layer.shape
        small_u8 = np.asarray(cv2.convertScaleAbs(layer), np.uint8).reshape(lh, lw, nc)
        if factor > 1:
            big = cv2.resize(small_u8, (lw * factor, lh * factor), interpolation=cv2.INTER_LINEAR)
            small_u8 = np.asarray(big, np.uint8).reshape(lh * factor, lw * factor, nc)
        out.append((small_u8, x0 * factor, y0 * factor))
    return out


def _crop_visible(layer: F32, pad: int, threshold: float = 0.5) -> tuple[F32, int, int] | None:
    """Crop a layer to where its last channel (alpha in grey levels) exceeds `threshold`; (crop, row0, col0)."""
    mask = (layer[..., -1] > threshold).astype(np.uint8)
    c0, r0, cw, rh = cv2.boundingRect(mask)
    if cw == 0 or rh == 0:
        return None
    r1, c1 = min(r0 + rh + pad, layer.shape[0]), min(c0 + cw + pad, layer.shape[1])
    r0, c0 = max(r0 - pad, 0), max(c0 - pad, 0)
    return layer[r0:r1, c0:c1], r0, c0
