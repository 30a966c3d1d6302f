"""The static part of a microscope frame: procedural fundus texture with the veins drawn on it, and the vignette.

Built once per scene (`build_background`), on a canvas `margin_px` larger than the image on each side so the
renderer can shift the eye (breathing motion) by cropping. Veins are drawn from an exact distance-to-
centreline field, so a vein of radius r is 2·r·px_per_m wide between its half-contrast edges.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from sim.scene import EyeScene
from sim.veins import Vein

F32 = NDArray[np.float32]
SEGMENT_CHUNK = 8


def _value_noise(rng: np.random.Generator, shape: tuple[int, int], cell_px: float) -> F32:
    """Smooth random field with features about `cell_px` wide, zero mean and unit-ish variance."""
    gh, gw = math.ceil(shape[0] / cell_px) + 3, math.ceil(shape[1] / cell_px) + 3
    grid = rng.standard_normal((gh, gw)).astype(np.float32)
    big = cv2.resize(grid, (int(gw * cell_px), int(gh * cell_px)), interpolation=cv2.INTER_CUBIC)
    oy, ox = int(cell_px), int(cell_px)
    return np.ascontiguousarray(big[oy:oy + shape[0], ox:ox + shape[1]])


def fundus_texture(rng: np.random.Generator, shape: tuple[int, int]) -> tuple[F32, F32]:
    """(fine texture, choroidal mottling) fields: fractal grain and a blotchy network of darker interstices."""
    fine = np.zeros(shape, np.float32)
    for cell, amp in ((160, 0.8), (70, 0.6), (30, 0.45), (12, 0.3), (5, 0.25), (2.5, 0.2)):
        fine += amp * _value_noise(rng, shape, cell)
    fine /= float(fine.std()) + 1e-6
    ridge = np.abs(_value_noise(rng, shape, 45.0)) + 0.6 * np.abs(_value_noise(rng, shape, 22.0))
    mottle = 1.0 - np.clip(ridge / float(np.percentile(ridge, 90)), 0.0, 1.0)  # 1 in the dark interstices
    mottle = np.asarray(cv2.GaussianBlur(mottle, (0, 0), 2.0), np.float32)
    return fine, (mottle - float(mottle.mean())).astype(np.float32)


def vein_distance_field(vein: Vein, to_px: NDArray[np.float64], px_per_m: float,
                        shape: tuple[int, int]) -> tuple[F32, F32, tuple[int, int, int, int]]:
    """Exact pixel distance to the vein centreline and the radius (px) there, within the vein's bounding box.

    Returns (distance, radius, (y0, y1, x0, x1)) where the maps cover shape[y0:y1, x0:x1].
    """
    pts = vein.centreline_m @ to_px[:, :2].T + to_px[:, 2]
    rad = vein.radius_m * px_per_m
    reach = float(rad.max()) + 4.0
    x0 = int(max(math.floor(pts[:, 0].min() - reach), 0))
    x1 = int(min(math.ceil(pts[:, 0].max() + reach) + 1, shape[1]))
    y0 = int(max(math.floor(pts[:, 1].min() - reach), 0))
    y1 = int(min(math.ceil(pts[:, 1].max() + reach) + 1, shape[0]))
    dist = np.full((max(y1 - y0, 0), max(x1 - x0, 0)), np.inf, np.float32)
    radius = np.zeros_like(dist)
    for s0 in range(0, pts.shape[0] - 1, SEGMENT_CHUNK):
        a = pts[s0:s0 + SEGMENT_CHUNK + 1]
        ra = rad[s0:s0 + SEGMENT_CHUNK + 1]
        bx0 = int(max(math.floor(a[:, 0].min() - reach), x0))
        bx1 = int(min(math.ceil(a[:, 0].max() + reach) + 1, x1))
        by0 = int(max(math.floor(a[:, 1].min() - reach), y0))
        by1 = int(min(math.ceil(a[:, 1].max() + reach) + 1, y1))
        if bx1 <= bx0 or by1 <= by0:
            continue
        gy, gx = np.mgrid[by0:by1, bx0:bx1].astype(np.float32)
        p = np.stack([gx, gy], axis=-1)[:, :, None, :]  # (h, w, 1, 2)
        start = a[:-1][None, None].astype(np.float32)
        seg = (a[1:] - a[:-1])[None, None].astype(np.float32)
        t = np.clip(np.sum((p - start) * seg, -1) / np.maximum(np.sum(seg * seg, -1), 1e-12), 0.0, 1.0)
        d2 = np.sum((p - start - t[..., None] * seg) ** 2, -1)
        k = np.argmin(d2, axis=-1)
        dk = np.sqrt(np.take_along_axis(d2, k[..., None], -1)[..., 0])
        tk = np.take_along_axis(t, k[..., None], -1)[..., 0]
        rk = ra[:-1][k] + tk * (ra[1:][k] - ra[:-1][k])
        sub_d = dist[by0 - y0:by1 - y0, bx0 - x0:bx1 - x0]
        sub_r = radius[by0 - y0:by1 - y0, bx0 - x0:bx1 - x0]
        better = dk < sub_d
        sub_d[better] = dk[better]
        sub_r[better] = rk[better]
    return dist, radius, (y0, y1, x0, x1)


def draw_vein(canvas: F32, vein: Vein, to_px: NDArray[np.float64], px_per_m: float,
              vein_bgr: NDArray[np.float32], opacity: float, reflex: float) -> None:
    """Blend one vein into the BGR float canvas: dark red tube, rounded shading, light central reflex."""
    dist, radius, (y0, y1, x0, x1) = vein_distance_field(vein, to_px, px_per_m, canvas.shape[:2])
    if dist.size == 0:
        return
    safe_r = np.maximum(radius, 1.0)
    edge = np.clip((radius - dist) / 1.4 + 0.5, 0.0, 1.0)  # soft 1.4 px edge centred on d = r
    edge = edge * edge * (3.0 - 2.0 * edge)
    q = np.clip(dist / safe_r, 0.0, 1.0)
    shade = 1.0 + 0.18 * q**6  # the blood column thins only right at the walls
    glow = reflex * np.exp(-((dist / (0.16 * safe_r)) ** 2))
    roi = canvas[y0:y1, x0:x1]
    colour = vein_bgr[None, None, :] * shade[..., None]
    colour = colour + glow[..., None] * (roi - colour) * 0.9
    alpha = (opacity * edge)[..., None]
    roi[...] = roi * (1.0 - alpha) + colour * alpha


def world_to_canvas(scene: EyeScene, margin_px: int) -> NDArray[np.float64]:
    """2×3 affine taking world XY (m) to canvas pixels (image pixels shifted by the margin)."""
    cam = scene.camera
    cx, cy = cam.centre_px
    s = cam.px_per_m
    return np.array([[s, 0.0, cx + margin_px], [0.0, -s, cy + margin_px]])


def build_background(scene: EyeScene, margin_px: int) -> NDArray[np.uint8]:
    """Render the retina with its veins onto a (H + 2m, W + 2m, 3) uint8 BGR canvas."""
    cam, look = scene.camera, scene.appearance
    shape = (cam.height_px + 2 * margin_px, cam.width_px + 2 * margin_px)
    rng = np.random.default_rng(look.texture_seed)
    fine, mottle = fundus_texture(rng, shape)
    base = np.asarray(look.base_bgr, np.float32)
    # Pigment modulates blue/green more than red; mottling darkens the choroidal interstices.
    channel_gain = np.array([1.3, 1.15, 0.8], np.float32)
    mod = 1.0 + look.texture_contrast * fine[..., None] * channel_gain - 1.6 * look.mottle_contrast * (
        mottle[..., None] * channel_gain)
    canvas = (base[None, None, :] * mod).astype(np.float32)
    to_px = world_to_canvas(scene, margin_px)
    vein_bgr = np.asarray(look.vein_bgr, np.float32)
    for vein in scene.veins:
        draw_vein(canvas, vein, to_px, cam.px_per_m, vein_bgr, look.vein_opacity, look.reflex_strength)
    canvas = np.asarray(cv2.GaussianBlur(canvas, (0, 0), look.global_blur_sigma_px), np.float32)
    return np.clip(canvas + 0.5, 0, 255).astype(np.uint8)


def build_illumination(scene: EyeScene) -> NDArray[np.uint8]:
    """Vignette and light-spot falloff as a (H, W, 3) uint8 gain image (255 = full light)."""
    cam, look = scene.camera, scene.appearance
    cx, cy = cam.centre_px
    gy, gx = np.mgrid[0:cam.height_px, 0:cam.width_px].astype(np.float32)
    lx, ly = cx + look.illumination_centre_px[0], cy + look.illumination_centre_px[1]
    rmax = math.hypot(cx, cy) * 1.15
    rr = np.sqrt((gx - lx) ** 2 + (gy - ly) ** 2) / rmax
    gain = 1.0 - look.vignette_strength * np.clip(rr, 0.0, 1.2) ** 2.4
    gain = np.clip(gain, 0.05, 1.0)
    return np.repeat((gain * 255.0 + 0.5).astype(np.uint8)[..., None], 3, axis=2)
