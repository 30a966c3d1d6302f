"""Rasterize tapered tubes (the needle and its shadow) into a small ROI, and blur them with a per-pixel sigma.

A tube is a chain of `TubePiece`s in image pixels. `render_bands` splits it into blur bands (the compiled
`band_table` cuts each piece to the part whose blur falls in a band and clips it to the view), and the
compiled `rasterize_tubes` gives, per ROI pixel, the antialiased coverage of the union, the signed lateral
position across the nearest piece (−1…1, for shading) and the linearly interpolated per-piece scalars
(height, distance from the tip). `blur_variable` blurs a layer
with a sigma that varies per pixel by blending a small stack of uniformly blurred copies; big sigmas are
blurred at reduced resolution so a strongly defocused shaft stays cheap.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from sim.render_kernels import (
    accumulate_level,
    band_sigma,
    band_table,
    blur_levels,
    clip_span,
    rasterize_tubes,
    visible_box,
)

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
    inside, t0, t1 = clip_span(float(p0[0]), float(p0[1]), float(p1[0]), float(p1[1]), float(lo[0]),
                               float(lo[1]), float(hi[0]), float(hi[1]))
    return (t0, t1) if inside else None


@dataclass(frozen=True)
class BlurLaw:
    """sigma(q) = min(base + per_unit·max(|q − centre| − dead, 0), cap), in pixels."""

    base_px: float
    per_unit_px: float
    centre: float = 0.0
    dead: float = 0.0
    cap_px: float = 16.0


def piece_table(pieces: list[TubePiece]) -> NDArray[np.float64]:
    """The (n, 13) float64 table of `pieces` that the compiled rasterizer reads (PIECE_COLUMNS order)."""
    return np.array([(pc.p0[0], pc.p0[1], pc.p1[0], pc.p1[1], pc.r0, pc.r1, pc.q0, pc.q1, pc.aux0, pc.aux1,
                      float(pc.cap0), float(pc.cap1), pc.tone) for pc in pieces], np.float64).reshape(-1, 13)


def _downscale(sigma_px: float) -> int:
    """The factor a blur of `sigma_px` (> 2 px) runs downsampled by."""
    return int(min(2 ** math.floor(math.log2(sigma_px / 1.5)), 8))


def _small_sigma(sigma_px: float, f: int) -> float:
    """The sigma, in 1/f pixels, that leaves `sigma_px` after the block-average down and bilinear up."""
    return math.sqrt(max(sigma_px * sigma_px - 0.25 * f * f, 0.25)) / f


def _pad_to(layer: F32, f: int) -> F32:
    """The layer with zero rows and columns added to make its size a multiple of f (itself when it is)."""
    h, w = layer.shape[:2]
    if not (h % f or w % f):
        return layer
    padded = np.zeros((-(-h // f) * f, -(-w // f) * f, *layer.shape[2:]), np.float32)
    padded[:h, :w] = layer
    return padded


def _blur_uniform(layer: F32, sigma_px: float) -> F32:
    """Gaussian blur; sigmas above 2 px run on a downsampled copy."""
    if sigma_px <= 0.0:
        return layer
    if sigma_px <= 2.0:
        return np.asarray(cv2.GaussianBlur(layer, (0, 0), sigma_px), np.float32).reshape(layer.shape)
    f = _downscale(sigma_px)
    h, w = layer.shape[:2]
    if h % f or w % f:  # pad to a multiple of f so down- and up-sampling stay aligned
        return _blur_uniform(_pad_to(layer, f), sigma_px)[:h, :w]
    small = cv2.resize(layer, (w // f, h // f), interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), _small_sigma(sigma_px, f))
    big = cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR)
    return np.asarray(big, np.float32).reshape(layer.shape)


def _gaussian_reach_px(sigma_px: float) -> int:
    """Pixels either side that cv2.GaussianBlur (float images, automatic size) reads at `sigma_px`."""
    return (round(sigma_px * 8.0 + 1.0) | 1) // 2


def _level_window(box: Sequence[int], sigma_px: float, h: int, w: int) -> tuple[int, int, int, int]:
    """The part (r0, r1, c0, c1) of an (h, w) layer that blurring at `sigma_px` must see so that every pixel
    of `box` comes out as in the whole layer's blur: the box grown by the blur's reach (for a downsampled
    blur: its factor f, the bilinear upsampling's neighbour and the small image's reach, in whole f
    blocks), cut at the layer, whose own border the whole layer's blur treats the same way."""
    r0, r1, c0, c1 = box
    if sigma_px <= 2.0:
        m = _gaussian_reach_px(sigma_px)
        return max(r0 - m, 0), min(r1 + m, h), max(c0 - m, 0), min(c1 + m, w)
    f = _downscale(sigma_px)
    m = _gaussian_reach_px(_small_sigma(sigma_px, f)) + 2  # small pixels
    hs, ws = -(-h // f), -(-w // f)
    return (max(r0 // f - m, 0) * f, min((r1 - 1) // f + 1 + m, hs) * f,
            max(c0 // f - m, 0) * f, min((c1 - 1) // f + 1 + m, ws) * f)


def blur_variable(layer: F32, sigma_px: F32) -> F32:
    """Blur a (h, w, c) layer so each pixel sees about its own sigma: a blend of its two nearest stack levels.

    Each level is blurred only over the pixels that draw on it (and the context its blur reads): the same
    numbers as blurring the whole layer at every level (to the last float32 bit, which OpenCV's vector and
    scalar loops round differently), for about two thirds of the work.
    """
    level, lo, hi, boxes = blur_levels(np.ascontiguousarray(sigma_px, np.float32), len(STACK_SIGMAS_PX))
    out = np.zeros_like(layer)
    h, w = layer.shape[:2]
    padded: dict[int, F32] = {}
    box_rows: list[list[int]] = boxes.tolist()  # Python ints: cheaper to index and slice with than int64s
    for k in range(lo, hi + 1):  # a level no pixel draws on adds exactly zero
        b0, b1, b2, b3 = box = box_rows[k]
        if b1 == 0:
            continue
        sigma = STACK_SIGMAS_PX[k]
        r0, r1, c0, c1 = _level_window(box, sigma, h, w)
        src = layer
        if sigma > 2.0:  # a downsampled blur reads whole f×f blocks of the layer padded with zeros
            f = _downscale(sigma)
            if f not in padded:
                padded[f] = _pad_to(layer, f)
            src = padded[f]
        blurred = _blur_uniform(src[r0:r1, c0:c1], sigma)
        accumulate_level(out[b0:b1, b2:b3], blurred[b0 - r0:b1 - r0, b2 - c0:b3 - c0], level[b0:b1, b2:b3], k)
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
    table = piece_table(pieces)
    for factor, lo, hi in BANDS:
        # the band's pieces (sharper or blurrier parts cut off, clipped to the view) at 1/factor, and its ROI
        band, x0, y0, w, h, reach, q_fill = band_table(
            table, law.base_px, law.per_unit_px, law.centre, law.dead, law.cap_px, lo, hi, factor,
            view_lo[0], view_lo[1], view_hi[0], view_hi[1], ROI_ALIGN)
        if band.shape[0] == 0:
            continue
        ras = TubeRaster(*rasterize_tubes(band, x0, y0, w, h, reach, q_fill))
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
    r0, r1, c0, c1 = visible_box(layer, threshold)
    if r1 == 0:
        return None
    r1, c1 = min(r1 + pad, layer.shape[0]), min(c1 + pad, layer.shape[1])
    r0, c0 = max(r0 - pad, 0), max(c0 - pad, 0)
    return layer[r0:r1, c0:c1], r0, c0
