"""Needle–vein contact by the drop of normalized cross-correlation (the paper's eqs. 1–2).

When lowering starts, `NccContactDetector.start` captures a template of the needle around the tip. Each
frame, `update` runs `cv2.matchTemplate(..., TM_CCOEFF_NORMED)` in a small ROI around the template's
place and reports f = (max NCC_t0 − max NCC_t) / max NCC_t0; contact when f ≥ γ for `confirm_frames`
frames in a row. The score is returned every frame (`NccReading`) for introspection. A featureless
template (low grey-level spread) or a NaN score is a reading with `valid=False` and a reason, never a
contact and never an exception.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from rvc_bt.errors import UsageError


@dataclass(frozen=True)
class NccSettings:
    """γ (relative NCC drop), template and ROI geometry (px), featureless guard (grey levels), debounce."""

    gamma: float = 0.08  # with the rise check below; chosen on lowering traces of seeds 100-139 (docs/perception.md)
    template_half_px: int = 14  # template is (2h+1) px square, centred on the tip
    template_back_px: int = 0  # and shifted this far back along the needle (0: the dimple ahead of the tip counts)
    search_margin_px: int = 6  # ROI = template box grown by this on every side
    min_template_std: float = 3.0
    confirm_frames: int = 1
    # Sudden-change confirmation (ours, on top of eq. 2): the drop must also have risen by `min_rise` within
    # the last `rise_frames` frames. Defocus and the converging shadow raise the drop slowly during the
    # descent; the needle's bending at contact raises it within a few frames. 0 disables it.
    rise_frames: int = 4
    min_rise: float = 0.06
    # The rise window is a travel: rise_frames frames at this tip speed (where γ and the rise were chosen). A
    # slower lowering (`start(..., speed_um_per_frame=)`) bends the needle as far over more frames, so its
    # window grows to the same travel (never shrinks below rise_frames).
    rise_reference_um_per_frame: float = 100.0 / 30.0  # 0.1 mm/s at 30 Hz

    def __post_init__(self) -> None:
        if not (0.0 < self.gamma < 1.0):
            raise UsageError(f"NccSettings.gamma must be in (0, 1), got {self.gamma}")
        if self.rise_frames < 1 or not 0.0 <= self.min_rise < 1.0:
            raise UsageError(f"NccSettings: rise_frames >= 1 and 0 <= min_rise < 1; got {self.rise_frames}, "
                             f"{self.min_rise}")
        if self.template_half_px < 3 or self.search_margin_px < 1 or self.confirm_frames < 1:
            raise UsageError(f"NccSettings: template_half_px >= 3, search_margin_px >= 1, confirm_frames >= 1; "
                             f"got {self.template_half_px}, {self.search_margin_px}, {self.confirm_frames}")


@dataclass(frozen=True)
class NccReading:
    """One frame's contact evidence: max NCC now and at t0, the relative drop, and the decision."""

    score: float  # max NCC_t in the ROI (nan when invalid)
    score0: float  # max NCC_t0 (the template against its own frame)
    drop: float  # eq. 1: (score0 - score) / score0 (nan when invalid)
    contact: bool
    valid: bool
    reason: str = ""
    peak_uv_px: tuple[float, float] | None = None


class NccContactDetector:
    """Arm with `start(image, tip_uv)` when lowering begins, then `update(image)` per frame (~0.1 ms)."""

    def __init__(self, settings: NccSettings | None = None) -> None:
        self.settings = settings or NccSettings()
        self._template: NDArray[np.uint8] | None = None
        self._box: tuple[int, int, int, int] | None = None  # ROI x0, y0, x1, y1 in the frame
        self._score0 = math.nan
        self._streak = 0
        self._drops: list[float] = []
        self._rise_frames = self.settings.rise_frames  # the rise window of this lowering (`start`)
        self.last: NccReading | None = None

    @property
    def roi_px(self) -> tuple[int, int, int, int] | None:
        """The search ROI (x0, y0, x1, y1) while armed, for overlays."""
        return self._box if self._template is not None else None

    @property
    def armed(self) -> bool:
        return self._template is not None

    def reset(self) -> None:
        """Disarm (a new lowering needs a new template)."""
        self._template, self._box, self._score0, self._streak, self.last = None, None, math.nan, 0, None
        self._drops = []

    def start(self, image_bgr: NDArray[np.uint8], tip_uv_px: tuple[float, float],
              axis_uv: tuple[float, float] = (1.0, 0.0), speed_um_per_frame: float | None = None) -> NccReading:
        """Capture the template around the tip (shifted back along `axis_uv`) and NCC_t0 on the same frame.

        `speed_um_per_frame`: how far the tip moves between frames; below the reference speed the rise check
        looks back over as many more frames (the same travel)."""
        self.reset()
        s = self.settings
        self._rise_frames = s.rise_frames
        if speed_um_per_frame is not None and math.isfinite(speed_um_per_frame) and speed_um_per_frame > 0:
            scaled = math.ceil(s.rise_frames * s.rise_reference_um_per_frame / speed_um_per_frame - 1e-9)
            self._rise_frames = max(s.rise_frames, min(scaled, 20 * s.rise_frames))
        gray = _gray(image_bgr)
        h, w = gray.shape
        ax = np.asarray(axis_uv, np.float64)
        ax = ax / max(float(np.linalg.norm(ax)), 1e-9)
        cu = tip_uv_px[0] - s.template_back_px * ax[0]
        cv = tip_uv_px[1] - s.template_back_px * ax[1]
        if not (math.isfinite(cu) and math.isfinite(cv)):
            return self._invalid(f"tip ({tip_uv_px[0]}, {tip_uv_px[1]}) px is not finite")
        half, margin = s.template_half_px, s.search_margin_px
        tx0, ty0 = int(round(cu)) - half, int(round(cv)) - half
        tx1, ty1 = tx0 + 2 * half + 1, ty0 + 2 * half + 1
        box = (tx0 - margin, ty0 - margin, tx1 + margin, ty1 + margin)
        if box[0] < 0 or box[1] < 0 or box[2] > w or box[3] > h:
            return self._invalid(f"template ROI {box} leaves the {w}x{h} frame")
        template = gray[ty0:ty1, tx0:tx1].copy()
        spread = float(template.std())
        if not spread >= s.min_template_std:
            return self._invalid(f"featureless template: grey-level std {spread:.2f} < {s.min_template_std}")
        self._template, self._box = template, box
        score0, peak = self._match(gray)
        if not (math.isfinite(score0) and score0 > 0):
            self._template = None
            return self._invalid(f"template does not match its own frame (max NCC {score0})")
        self._score0 = score0
        self._drops = [0.0]
        self.last = NccReading(score0, score0, 0.0, False, True, "armed", peak)
        return self.last

    def update(self, image_bgr: NDArray[np.uint8]) -> NccReading:
        """Score one frame against the template (blocks ~0.1 ms); invalid when not armed or NaN."""
        if self._template is None:
            return self._invalid("not armed: call start() when lowering begins")
        roi = _gray(image_bgr, self._box)
        if float(roi.std()) < 0.5 * self.settings.min_template_std:  # blank or saturated frame: no evidence
            self._streak = 0
            return self._invalid(f"flat ROI (grey-level std {float(roi.std()):.2f}): no evidence", keep_armed=True)
        score, peak = self._match(roi)
        if not math.isfinite(score):
            self._streak = 0
            return self._invalid("NCC is NaN (flat ROI)", keep_armed=True)
        drop = (self._score0 - score) / self._score0
        s = self.settings
        self._drops.append(drop)
        del self._drops[:-(self._rise_frames + 1)]
        sudden = s.min_rise <= 0 or drop - min(self._drops[:-1], default=0.0) >= s.min_rise
        if self._streak > 0:
            sudden = True  # already confirming: the rise was seen when the streak began
        self._streak = self._streak + 1 if drop >= s.gamma and sudden else 0
        contact = self._streak >= self.settings.confirm_frames
        self.last = NccReading(score, self._score0, drop, contact, True, "", peak)
        return self.last

    # --- helpers ----------------------------------------------------------------------------------------

    def _match(self, roi_or_gray: NDArray[np.uint8]) -> tuple[float, tuple[float, float] | None]:
        assert self._template is not None and self._box is not None
        x0, y0, x1, y1 = self._box
        roi = roi_or_gray if roi_or_gray.shape == (y1 - y0, x1 - x0) else roi_or_gray[y0:y1, x0:x1]
        result = cv2.matchTemplate(roi, self._template, cv2.TM_CCOEFF_NORMED)
        result = np.where(np.isfinite(result), result, -np.inf)
        _, best, _, loc = cv2.minMaxLoc(result)
        if not math.isfinite(best):
            return math.nan, None
        half = self.settings.template_half_px
        return float(best), (float(x0 + loc[0] + half), float(y0 + loc[1] + half))

    def _invalid(self, reason: str, keep_armed: bool = False) -> NccReading:
        if not keep_armed:
            self._template = None
        self.last = NccReading(math.nan, self._score0, math.nan, False, False, reason)
        return self.last


def _gray(image_bgr: NDArray[np.uint8], box: tuple[int, int, int, int] | None = None) -> NDArray[np.uint8]:
    """Grey levels of the image (or of a box of it: cheap, the ROI only)."""
    if box is not None:
        x0, y0, x1, y1 = box
        image_bgr = image_bgr[y0:y1, x0:x1]
    if image_bgr.ndim == 2:
        return np.ascontiguousarray(image_bgr)
    return np.asarray(cv2.cvtColor(np.ascontiguousarray(image_bgr), cv2.COLOR_BGR2GRAY), np.uint8)
