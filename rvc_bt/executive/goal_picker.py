"""Choose a goal on a vein from pixels alone, for `rvc-bt run` without `--goal` (a stand-in for the click).

Veins are dark, elongated and 8–16 px wide at 136 px/mm: a black-hat of the green channel, thresholded,
gives a vessel mask; its distance transform gives centrelines with their half widths, and the structure
tensor of the mask the local vein direction. The pick is the widest centreline point within reach of the
tip, away from the needle and its shadow and from the image border, on a vein that runs along the needle's
approach (as a surgeon picks it: a needle at ~25° to the retina crossing a vein steeply has only a few tens
of µm of lumen before the far wall). No simulator truth is used.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from numpy.typing import NDArray

from rvc_bt.errors import UsageError


def vessel_mask(image_bgr: NDArray[np.uint8], kernel_px: int = 31) -> NDArray[np.uint8]:
    """Binary mask (255) of dark tubular structures."""
    channel = image_bgr[:, :, 1] if image_bgr.ndim == 3 else image_bgr
    green = cv2.GaussianBlur(np.ascontiguousarray(channel), (5, 5), 0)
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (kernel_px, kernel_px))
    blackhat = cv2.morphologyEx(green, cv2.MORPH_BLACKHAT, kernel)
    _, mask = cv2.threshold(blackhat, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    return np.asarray(cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)), dtype=np.uint8)


def vein_direction(mask: NDArray[np.uint8], sigma_px: float = 6.0) -> NDArray[np.float64]:
    """Per pixel, the angle (rad, image axes, modulo π) along which the masked vessel runs.

    The mask's gradients point across a vessel; the structure tensor's dominant orientation is that
    across-direction, and the vessel runs perpendicular to it.
    """
    return vein_orientation(mask, sigma_px)[0]


def vein_orientation(mask: NDArray[np.uint8], sigma_px: float = 6.0) -> tuple[NDArray[np.float64],
                                                                               NDArray[np.float64]]:
    """Per pixel: the vessel's direction (as `vein_direction`) and the structure tensor's coherence in [0, 1].

    Coherence is 1 where one straight vessel passes and drops where vessels cross or branch (two
    orientations in the window): the centreline's widest points lie there, and a goal there is ambiguous.
    """
    m = cv2.GaussianBlur(mask.astype(np.float32) / 255.0, (0, 0), 2.0)
    gx = cv2.Sobel(m, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(m, cv2.CV_32F, 0, 1, ksize=3)
    jxx = cv2.GaussianBlur(gx * gx, (0, 0), sigma_px)
    jyy = cv2.GaussianBlur(gy * gy, (0, 0), sigma_px)
    jxy = cv2.GaussianBlur(gx * gy, (0, 0), sigma_px)
    across = 0.5 * np.arctan2(2.0 * jxy, jxx - jyy)
    coherence = np.sqrt((jxx - jyy) ** 2 + 4.0 * jxy * jxy) / np.maximum(jxx + jyy, 1e-9)
    return np.asarray(across + math.pi / 2.0, dtype=np.float64), np.asarray(coherence, dtype=np.float64)


def pick_goal(image_bgr: NDArray[np.uint8], tip_uv_px: tuple[float, float], reach_px: float = 180.0,
              min_half_width_px: float = 3.5, border_px: int = 40,
              needle_keepout_px: float = 40.0, approach_from_uv_px: tuple[float, float] | None = None,
              max_approach_angle_deg: float = 25.0, junction_keepout_px: int = 24,
              min_coherence: float = 0.6, max_half_width_px: float = 9.0,
              max_widening: float = 1.2, widening_window_px: int = 40) -> tuple[float, float]:
    """Return a goal pixel (u, v) on a vein near the tip (within `reach_px` when there is one there, else
    anywhere in view); UsageError when there is none.

    `approach_from_uv_px`: where the needle comes from in the image (the trocar's pixel, usually off the
    image); when given, only points whose vein runs within `max_approach_angle_deg` of the line from there
    are chosen: in reach if there is a clean one there (no junction, no merge), else anywhere in view; only
    without any does a misaligned point win (the best-aligned one, with a smaller score).
    Points within `junction_keepout_px` of a crossing or branching (structure-tensor coherence below
    `min_coherence`) are chosen only when nothing else is in reach: there the mask is widest, so the
    centreline's maximum lands between the vessels, up to a radius off either. So are centreline points
    wider than `max_half_width_px` (9 px ≈ 66 µm at 136 px/mm, above the widest single vein, 60 µm, plus
    blur): two veins running side by side merge into one wide band there; and points more than
    `max_widening` times wider than the narrowest centreline within `widening_window_px` (a narrow-angle
    branching, where two vessels merge before they part, keeps a high coherence but widens).
    """
    height, width = image_bgr.shape[:2]
    mask = vessel_mask(image_bgr)
    distance = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
    # Ridge of the distance transform = centreline.
    ridge = (distance >= cv2.dilate(distance, np.ones((3, 3), np.uint8)) - 1e-3) & (distance >= min_half_width_px)
    vs, us = np.nonzero(ridge)
    if us.size == 0:
        raise UsageError("no vein found in the first frame to choose a goal from; pass --goal X,Y")
    tu, tv = tip_uv_px
    offset_u, offset_v = us - tu, vs - tv
    reach = np.hypot(offset_u, offset_v)
    # The needle and its shadow come in from the left of the tip: keep the goal ahead of it or well aside.
    behind_needle = (offset_u < 0) & (np.abs(offset_v) < needle_keepout_px)
    inside = (us > border_px) & (us < width - border_px) & (vs > border_px) & (vs < height - border_px)
    in_view = inside & ~behind_needle & (reach > 10)
    ok = in_view & (reach < reach_px)
    if not np.any(ok):  # veins only far off (an eye with veins near the edges): any vein in view will do
        ok = in_view
    if not np.any(ok):
        raise UsageError("no vein in view away from the needle and the image border to choose a goal from; "
                         "pass --goal X,Y")
    # Prefer wide, straight-ish vein points (high distance) that are close to the tip.
    score = distance[vs, us] - 0.01 * reach
    direction, coherence = vein_orientation(mask)
    on_vessel = np.where(mask > 0, coherence, 1.0).astype(np.float32)  # background does not count
    size = 2 * junction_keepout_px + 1
    near_junction = cv2.erode(on_vessel, np.ones((size, size), np.uint8))[vs, us] < min_coherence
    ridge_width = np.where(ridge, distance, np.float32(1e6)).astype(np.float32)
    window = 2 * widening_window_px + 1
    narrowest = cv2.erode(ridge_width, np.ones((window, window), np.uint8))[vs, us]
    merged = (distance[vs, us] > max_half_width_px) | (distance[vs, us] > max_widening * narrowest)
    score = score - np.where(near_junction | merged, 50.0, 0.0)  # a crossing or a merge only as a last resort
    if approach_from_uv_px is not None:
        along = direction[vs, us]
        au, av = us - approach_from_uv_px[0], vs - approach_from_uv_px[1]
        cos = np.abs(np.cos(along) * au + np.sin(along) * av) / np.maximum(np.hypot(au, av), 1e-9)
        aligned = cos >= math.cos(math.radians(max_approach_angle_deg))
        score = score + np.where(aligned, 0.0, -100.0 * (1.0 - cos))  # misaligned only as a last resort
        # Inserting across a vein skids the tip towards its flank, where the lumen is shallow and the pop
        # can reach the lower wall: a clean aligned point anywhere in view beats every misaligned one in reach.
        clean_aligned = aligned & ~(near_junction | merged)
        if not np.any(ok & clean_aligned) and np.any(in_view & clean_aligned):
            ok = in_view & clean_aligned
    best = int(np.argmax(np.where(ok, score, -np.inf)))
    return float(us[best]), float(vs[best])


def on_a_vein(image_bgr: NDArray[np.uint8], goal_px: tuple[float, float], tolerance_px: float = 4.0) -> bool:
    """Whether a vessel-mask pixel lies within `tolerance_px` of the goal (a goal must be on a vein)."""
    mask = vessel_mask(image_bgr)
    height, width = mask.shape
    u, v = int(round(goal_px[0])), int(round(goal_px[1]))
    r = int(np.ceil(tolerance_px))
    window = mask[max(v - r, 0):min(v + r + 1, height), max(u - r, 0):min(u + r + 1, width)]
    return bool(window.size and window.max() > 0)


SNAP_REACH_PX = 12.0  # a goal on a vein moves to the nearest centreline point this close (~90 µm at 136 px/mm)


def snap_to_vein(image_bgr: NDArray[np.uint8], goal_px: tuple[float, float], tolerance_px: float = 4.0,
                 reach_px: float = SNAP_REACH_PX) -> tuple[float, float] | None:
    """The vein centreline pixel nearest a goal that is on a vein (`on_a_vein`), or the goal itself when no
    centreline point lies within `reach_px`; None when the goal is on no vein.

    A click beside a vein's dark edge passes the on-a-vein check but would put the tip on the retina next to
    it (no contact to detect, tissue damage): the centre is what the surgeon meant, and where the lumen is
    deepest.
    """
    mask = vessel_mask(image_bgr)
    height, width = mask.shape
    u, v = int(round(goal_px[0])), int(round(goal_px[1]))
    r = int(np.ceil(tolerance_px))
    window = mask[max(v - r, 0):min(v + r + 1, height), max(u - r, 0):min(u + r + 1, width)]
    if not (window.size and window.max() > 0):
        return None
    distance = cv2.distanceTransform(mask, cv2.DIST_L2, 5)  # the whole frame's, as `pick_goal` sees it
    ridge = (distance >= cv2.dilate(distance, np.ones((3, 3), np.uint8)) - 1e-3) & (distance >= 1.5)
    vs, us = np.nonzero(ridge)
    if us.size == 0:
        return goal_px
    gaps = np.hypot(us - goal_px[0], vs - goal_px[1])
    best = int(np.argmin(gaps))
    if gaps[best] > reach_px:
        return goal_px
    return float(us[best]), float(vs[best])
