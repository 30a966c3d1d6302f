"""Needle-tip localization with sub-pixel precision, tracked between frames, with a confidence.

`TipTracker.update(image, prior)` searches a window around a prior — the robot's kinematic tip mapped
through the calibration, else the last estimate — and falls back to a whole-frame search to re-acquire.
Within the window it straightens a strip along the needle axis, fits the ridge's centre line across the
needle, and finds where the ridge falls to half its height along it: that crossing (plus a fixed,
measured offset for the taper) is the tip. "Not visible" is a state with a confidence, never an exception.

With a kinematic prior, the reported tip is filtered: the offset between the measured tip and the prior
(calibration error, deflection) changes slowly, so it is tracked with a scalar Kalman filter whose
measurement variance grows with defocus (the ridge's width across the needle) and falls with contrast
over noise. In focus a frame's measurement wins outright; high above the retina (blur σ 3–5 px, where a
single frame scatters by 1–3 px and now and then by 20 px) the frames are averaged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from rvc_bt.perception.needle_image import FloatImage, needle_channel, sample_strip
from rvc_bt.perception.tip_kernels import (
    column_medians,
    edge_residuals,
    median_of,
    ridge_centre_line,
    trace_ridge,
    warm_up,
)

TipState = Literal["tracking", "acquired", "lost"]
Array = NDArray[np.float64]


@dataclass(frozen=True)
class TipPrior:
    """Where the tip should be (px) and which way the tip segment points in the image (unit, elbow → tip)."""

    uv_px: tuple[float, float]
    axis_uv: tuple[float, float] = (1.0, 0.0)


@dataclass(frozen=True)
class TipEstimate:
    """One frame's answer: the tip pixel (u, v), the image axis, a confidence in [0, 1] and the state."""

    uv_px: tuple[float, float] | None
    axis_uv: tuple[float, float] | None
    confidence: float
    state: TipState
    contrast: float = 0.0  # ridge height over the background, grey levels
    held: bool = False  # the frame's measurement was held back as a jump: uv_px is the filter's prediction

    @property
    def visible(self) -> bool:
        return self.uv_px is not None


@dataclass(frozen=True)
class TipTrackerSettings:
    """Search geometry (px), the detection threshold (contrast over noise) and the taper offset (px)."""

    back_px: int = 48  # strip length behind the prior
    ahead_px: int = 32  # and ahead of it
    half_width_px: int = 9  # strip half width across the needle
    level_fraction: float = 0.5  # crossing height, fraction of the ridge height
    tip_offset_px: float = 0.0  # added along the axis to the crossing (taper and blur bias)
    min_contrast_to_noise: float = 4.0
    # And an absolute floor (grey levels): the needle stands 28–125 above the retina at working heights;
    # bright choroid texture reaches ~7 (a needle-free frame must read "lost").
    min_contrast: float = 12.0
    max_jump_px: float = 25.0  # an estimate farther than this from the prior is refused
    # Motion consistency with the kinematic prior: an estimate that jumps more than this away from the last
    # accepted one moved by the prior's motion is held back for a frame (the prediction is reported); a
    # second frame that confirms the jump (within `confirm_px`) is accepted: real motion (a pop, a skid)
    # persists, a one-frame lock on the shadow or a vein edge does not. 0 disables it.
    max_inconsistency_px: float = 3.0
    confirm_px: float = 1.5
    # Offset filter (see the module docstring): the prior's own error at the first frame, how far the
    # true offset may drift per frame, and the gate in standard deviations of the innovation.
    prior_sd_px: float = 3.0
    drift_sd_px: float = 0.5
    gate_sigmas: float = 3.0
    # A jump BACK along the needle (toward the holder) is almost always a lock on the bend of a bowed tip
    # segment or the shaft: a real tip only sticks (gradually) or pops and skids forward. Such a jump needs
    # this many consecutive agreeing frames before it is believed.
    backward_confirm_frames: int = 8


class TipTracker:
    """Stateful tracker of one needle tip; `update` per frame (blocks ~1 ms, pure CPU)."""

    def __init__(self, settings: TipTrackerSettings | None = None) -> None:
        self.settings = settings or TipTrackerSettings()
        self.last: TipEstimate | None = None
        self._offset: Array | None = None  # filtered (estimate - kinematic prior), px
        self._offset_var = 0.0  # its variance, px²
        self._held: Array | None = None  # the offset of a jump waiting for confirmation
        self._held_count = 0  # consecutive frames that agreed with `_held`
        self._measured_var = 1.0  # variance of the last `_refine` measurement, px²
        self.held_frames = 0  # how many estimates were held back (for evaluation and logs)
        s = self.settings
        warm_up()  # the compiled loops load here, in set-up, not in the first frame
        self._s = np.arange(-s.back_px, s.ahead_px + 1, dtype=np.float32)
        self._t = np.arange(-s.half_width_px, s.half_width_px + 1, dtype=np.float32)

    def predict(self, prior: TipPrior) -> tuple[float, float]:
        """Where the tip is expected given the kinematic prior: the prior plus the filtered offset (the
        prior alone before any offset is known). For consumers that must look when a frame lost the tip."""
        if self._offset is None or not np.all(np.isfinite(self._offset)):
            return prior.uv_px
        return (prior.uv_px[0] + float(self._offset[0]), prior.uv_px[1] + float(self._offset[1]))

    def reset(self) -> None:
        """Forget the track (the next update searches from its prior or the whole frame)."""
        self.last = None
        self._offset = None
        self._held = None
        self._held_count = 0

    def update(self, image_bgr: NDArray[np.uint8], prior: TipPrior | None = None) -> TipEstimate:
        """Localize the tip in one frame; the prior (kinematics through calibration) wins over the track."""
        channel = image_bgr if image_bgr.ndim == 2 else image_bgr[:, :, 0]  # a view; crops copy it
        kinematic = prior is not None
        if prior is None and self.last is not None and self.last.uv_px is not None:
            prior = TipPrior(self.last.uv_px, self.last.axis_uv or (1.0, 0.0))
        estimate = None
        if prior is not None:
            estimate = self._refine(image_bgr, prior, "tracking")
        if estimate is None:
            found = self._acquire(channel, prior)
            if found is not None:
                estimate = self._refine(image_bgr, found, "acquired")
        if estimate is None:
            estimate = TipEstimate(None, None, 0.0, "lost")
        elif prior is not None and kinematic:
            estimate = self._consistent(estimate, np.asarray(prior.uv_px, dtype=np.float64))
        self.last = estimate
        return estimate

    def _consistent(self, estimate: TipEstimate, prior_uv: Array) -> TipEstimate:
        """Filter the offset from the kinematic prior; hold back a jump the filter does not expect.

        The gate is `gate_sigmas` standard deviations of the innovation, at least `max_inconsistency_px`;
        a jump past it is reported as the prediction for a frame, and accepted (the filter restarts on it)
        when the next frame confirms it within `confirm_px`: real motion (a pop, a skid) persists, a
        one-frame lock on the shadow or a vein edge does not. `max_inconsistency_px` 0 disables it all.
        """
        s = self.settings
        assert estimate.uv_px is not None
        if s.max_inconsistency_px <= 0:
            return estimate
        offset = np.asarray(estimate.uv_px, dtype=np.float64) - prior_uv
        measured_var = self._measured_var
        drift_var = s.drift_sd_px ** 2
        if not np.all(np.isfinite(offset)):
            self._offset, self._held = None, None
            return estimate
        if self._offset is None:
            if estimate.state == "acquired":  # the prior missed the needle: start on what was found
                self._offset, self._offset_var, self._held = offset, measured_var, None
                return estimate
            # Start from the prior, as uncertain as a calibration may be.
            self._offset, self._offset_var = np.zeros(2), max(s.prior_sd_px ** 2 - drift_var, 0.0)
        predicted_var = self._offset_var + drift_var
        innovation = offset - self._offset
        gate = max(s.max_inconsistency_px, s.gate_sigmas * math.sqrt(predicted_var + measured_var))
        if float(np.hypot(*innovation)) > gate:
            agrees = self._held is not None and float(np.hypot(*(offset - self._held))) <= s.confirm_px
            self._held_count = self._held_count + 1 if agrees else 1
            needed = s.backward_confirm_frames if _backward(innovation, estimate.axis_uv) else 2
            if self._held_count >= needed:
                self._offset, self._offset_var, self._held = offset, measured_var, None  # real motion
                self._held_count = 0
                return estimate
            self._held = offset
            self._offset_var = predicted_var
            self.held_frames += 1
            predicted = prior_uv + self._offset
            return TipEstimate((float(predicted[0]), float(predicted[1])), estimate.axis_uv,
                               estimate.confidence * 0.5, estimate.state, estimate.contrast, held=True)
        self._held, self._held_count = None, 0
        gain = predicted_var / (predicted_var + measured_var)
        self._offset = self._offset + gain * innovation
        self._offset_var = (1.0 - gain) * predicted_var
        fused = prior_uv + self._offset
        return TipEstimate((float(fused[0]), float(fused[1])), estimate.axis_uv, estimate.confidence,
                           estimate.state, estimate.contrast)

    # --- helpers ----------------------------------------------------------------------------------------

    def _refine(self, image: NDArray[np.uint8], prior: TipPrior, state: TipState) -> TipEstimate | None:
        s = self.settings
        axis = np.asarray(prior.axis_uv, dtype=np.float64)
        norm = float(np.hypot(*axis))
        if not (math.isfinite(norm) and norm > 1e-9) or not all(math.isfinite(c) for c in prior.uv_px):
            return None
        axis = axis / norm
        reach = s.back_px + s.half_width_px + 2
        u0, v0 = prior.uv_px
        h, w = image.shape[:2]
        x0, y0 = max(int(u0) - reach, 0), max(int(v0) - reach, 0)
        x1, y1 = min(int(u0) + reach + 1, w), min(int(v0) + reach + 1, h)
        if x1 - x0 < 8 or y1 - y0 < 8:
            return None
        roi = needle_contrast(image[y0:y1, x0:x1])
        origin = np.array([u0 - x0, v0 - y0])
        # Two passes: the first straightens along the prior axis, the second along the fitted centre line.
        crossing = None
        for _ in range(2):
            strip = sample_strip(roi, origin, axis, self._s, self._t)
            fit = self._centre_line(strip)
            if fit is None:
                return None
            offset_px, slope = fit
            normal = np.array([-axis[1], axis[0]])
            origin = origin + offset_px * normal
            axis = axis + slope * normal
            axis /= np.linalg.norm(axis)
        wide = sample_strip(roi, origin, axis, self._s, self._t)
        ridge = wide[s.half_width_px - 1:s.half_width_px + 2].mean(axis=0)  # the rows t = -1, 0, 1
        edge = np.concatenate([wide[:3], wide[-3:]], axis=0)
        background = column_medians(edge)
        # Pixel noise from neighbour differences along the strip: veins and shadow edges vary slowly there.
        noise = float(1.4826 / math.sqrt(2.0) * median_of(np.abs(np.diff(edge, axis=1)))) + 0.5
        height = ridge - background
        found = _half_crossing(height, s.back_px, s.level_fraction)
        if found is not None:  # again with the body window behind the first crossing, not the prior
            found = _half_crossing(height, int(round(found[0])), s.level_fraction)
        if found is None:
            return None
        crossing, contrast = found
        if contrast < max(s.min_contrast_to_noise * noise, s.min_contrast):
            return None
        straight_index = crossing
        width = _ridge_width(roi, origin, axis)
        crossing, edge_sigma = _fit_edge(height, crossing, defocused=width > DEFOCUSED_WIDTH_PX)
        self._measured_var = _measurement_sd(edge_sigma, contrast, noise, width) ** 2
        along = float(self._s[0]) + crossing + s.tip_offset_px
        tip = origin + along * axis
        bowed = self._follow_bow(roi, origin, axis, height, straight_index, contrast)
        if bowed is not None:
            prior_roi = np.array([u0 - x0, v0 - y0])
            gain = float(np.hypot(*(bowed[0] - tip)))
            if gain > FOLLOW_MIN_GAIN_PX and np.hypot(*(bowed[0] - prior_roi)) < np.hypot(*(tip - prior_roi)):
                tip, axis = bowed
        tip = tip + np.array([x0, y0])
        if float(np.hypot(tip[0] - u0, tip[1] - v0)) > s.max_jump_px:
            return None
        confidence = float(1.0 - math.exp(-contrast / (s.min_contrast_to_noise * noise)))
        return TipEstimate((float(tip[0]), float(tip[1])), (float(axis[0]), float(axis[1])), confidence, state,
                           contrast)

    def _follow_bow(self, roi: FloatImage, origin: Array, axis: Array, height: NDArray[np.float32],
                    straight_index: float, level: float) -> tuple[Array, Array] | None:
        """(tip, end direction) in ROI pixels, following the ridge past the straight strip's crossing.

        A tip stuck on tissue while the elbow keeps coming makes the tip segment bow sideways, and its last
        pixels run at an angle to the body: the straight strip loses the ridge early. One strip aligned with
        the body, wider and reaching further ahead, is sampled; the ridge is traced column by column from a
        few pixels before the crossing (moving at most `FOLLOW_MAX_SHIFT_PX` sideways per column); the
        straight profile behind plus the traced heights give a profile on which the tip is fitted as on a
        straight strip. None when the trace ends where the straight strip did (a straight needle).
        """
        s = self.settings
        start = int(math.floor(straight_index)) - FOLLOW_BACK_PX
        if start < 12:
            return None
        cols = self._s[start] + np.arange(0, FOLLOW_AHEAD_PX + 1, dtype=np.float32)
        grid = sample_strip(roi, origin, axis, cols, _FOLLOW_T_PX)  # (T, S)
        centre_row = int(np.argmin(np.abs(_FOLLOW_T_PX)))
        edges = column_medians(np.concatenate([grid[:3], grid[-3:]], axis=0))
        ahead = int(math.ceil(straight_index + FOLLOW_MIN_GAIN_PX)) - start
        if ahead >= cols.shape[0] or float((grid[:, ahead:] - edges[ahead:]).max()) < FOLLOW_SKIP_LEVEL * level:
            return None  # nothing bright anywhere ahead of the straight crossing: no bow to follow
        window = int(round(FOLLOW_MAX_SHIFT_PX / FOLLOW_T_STEP_PX))
        rows, traced, complete = trace_ridge(np.ascontiguousarray(grid, np.float32),
                                             np.ascontiguousarray(edges, np.float32), centre_row, window,
                                             s.level_fraction * level)
        if not complete:
            return None
        profile = np.concatenate([height[:start], traced])
        found = _half_crossing(profile, int(round(straight_index)) + 4, s.level_fraction)
        if found is None or abs(found[0] - straight_index) <= FOLLOW_MIN_GAIN_PX:
            return None  # the trace ends where the straight strip did: nothing to gain, skip the fit
        index = _fit_edge(profile, found[0])[0] + s.tip_offset_px - start
        if index <= 1.0 or index >= cols.shape[0] - 1:
            return None
        normal = np.array([-axis[1], axis[0]])
        t_path = (rows - centre_row) * FOLLOW_T_STEP_PX
        pts = origin[None, :] + cols[:, None].astype(np.float64) * axis[None, :] + t_path[:, None] * normal[None, :]
        i = int(math.floor(index))
        tip = pts[i] + (index - i) * (pts[i + 1] - pts[i])
        end_dir = pts[i + 1] - pts[max(i - 4, 0)]
        return tip, end_dir / max(float(np.hypot(*end_dir)), 1e-9)

    def _centre_line(self, strip: FloatImage) -> tuple[float, float] | None:
        """(offset across the needle at s = 0, slope ds/dt) of the ridge's centre line behind the prior."""
        s = self.settings
        back = strip[:, 4:s.back_px - 6]  # columns well behind the prior: the needle body
        if back.shape[1] < 6:
            return None
        offset, slope, used = ridge_centre_line(np.ascontiguousarray(back, np.float32), s.half_width_px,
                                                4 - s.back_px)
        if used < 6:
            return None
        if not (math.isfinite(slope) and math.isfinite(offset)) or abs(offset) > s.half_width_px:
            return None
        return float(offset), float(slope)

    def _acquire(self, channel: NDArray[np.uint8], prior: TipPrior | None) -> TipPrior | None:
        """Whole-frame search: the brightest elongated blob of the needle channel, its far end along the axis."""
        small = needle_channel(np.asarray(cv2.resize(np.ascontiguousarray(channel), None, fx=0.25, fy=0.25,
                                                     interpolation=cv2.INTER_AREA), dtype=np.uint8))
        mean, std = cv2.meanStdDev(small)
        thresh = float(mean[0][0] + 2.5 * std[0][0])
        mask = (small > thresh).astype(np.uint8)
        count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if count < 2:
            return None
        best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        if stats[best, cv2.CC_STAT_AREA] < 8:
            return None
        ys, xs = np.nonzero(labels == best)
        pts = np.column_stack([xs, ys]).astype(np.float64) * 4.0 + 1.5
        prior_axis = None if prior is None else np.asarray(prior.axis_uv, np.float64)
        if prior_axis is not None and np.all(np.isfinite(prior_axis)) and float(np.hypot(*prior_axis)) > 1e-9:
            axis = prior_axis
        else:  # no prior, or a degenerate axis (zero or not finite): the blob's own direction
            centred = pts - pts.mean(axis=0)
            axis = np.linalg.svd(centred, full_matrices=False)[2][0]
            if axis[0] < 0:  # the needle enters from the image's left (-X): its tip points right
                axis = -axis
        axis = axis / max(float(np.linalg.norm(axis)), 1e-9)
        end = pts[int(np.argmax(pts @ axis))]
        return TipPrior((float(end[0]), float(end[1])), (float(axis[0]), float(axis[1])))


# needle_contrast: red's weight, and an offset that keeps values positive like the grey levels they replace.
VEIN_NULLING_RED = 0.2
VEIN_NULLING_OFFSET = VEIN_NULLING_RED * 255.0

# Ridge following past a bow (see `_follow_bow`), ROI pixels.
FOLLOW_BACK_PX = 8  # start this many samples before the straight crossing, on the needle body
FOLLOW_AHEAD_PX = 30  # trace this far along the body axis
FOLLOW_MAX_SHIFT_PX = 1.5  # the traced ridge moves at most this far sideways per column
FOLLOW_MIN_GAIN_PX = 1.0  # a traced tip closer than this to the straight one keeps the straight one
# Skip the trace when every pixel of the band ahead of the straight crossing (+ the minimum gain) stays
# under this fraction of the ridge's height: the trace would end there and gain nothing (it is the
# costliest step of a frame, and a straight needle is the common case).
FOLLOW_SKIP_LEVEL = 0.4
FOLLOW_T_STEP_PX = 0.5
_FOLLOW_T_PX = np.arange(-14.0, 14.01, FOLLOW_T_STEP_PX, dtype=np.float32)

_SIGMAS_PX = np.array([0.5, 0.7, 0.9, 1.2, 1.5, 1.9, 2.4, 3.0, 3.7, 4.5, 5.5, 7.0])
_COARSE_SHIFTS_PX = np.arange(-4.0, 4.01, 0.5)
_COARSE_SIGMA_INDEX = np.array([0, 2, 4, 6, 8, 10, 11])  # every other σ for the coarse pass (smooth in σ)
# Defocused (ridge wider than DEFOCUSED_WIDTH_PX), the faint taper makes the half crossing fall well short
# of the tip (up to ~20 px at σ ≈ 5 px): the fit then looks further ahead.
DEFOCUSED_WIDTH_PX = 8.0
_DEFOCUSED_SHIFTS_PX = np.arange(-4.0, 12.01, 1.0)  # a blurred edge: smooth residual, 1 px steps, then fine
_AHEAD_PX, _DEFOCUSED_AHEAD_PX = 13, 22
_FINE_SHIFTS_PX = np.arange(-0.5, 0.51, 0.125)


# Measurement noise of one frame's tip (see `_measurement_sd`), px: a floor, the along-edge fit's share
# (its σ times noise over contrast, scaled at the typical in-focus contrast-to-noise of 30), and the
# defocus share, growing with the square of the ridge's equivalent width above `FOCUSED_WIDTH_PX` (5–7 px
# at working heights, 9–12 px at 0.9–1.5 mm, where single frames scatter by 1–3 px and more).
MEASURED_SD_FLOOR_PX = 0.2
EDGE_SD_PER_SIGMA = 0.25
TYPICAL_CONTRAST_TO_NOISE = 30.0
FALLBACK_EDGE_SIGMA_PX = 5.0  # when the edge fit fell back to the crossing
FOCUSED_WIDTH_PX = 7.0
DEFOCUS_SD_PER_WIDTH2 = 0.5
_WIDTH_S_PX = np.arange(-44.0, -5.0, 2.0, dtype=np.float32)  # the body, well behind the prior
_WIDTH_T_PX = np.arange(-16.0, 17.0, dtype=np.float32)  # wide enough for σ ≈ 5 px


def needle_contrast(image: NDArray[np.uint8]) -> FloatImage:
    """The tracker's working channel of a BGR crop: blue minus `VEIN_NULLING_RED` × red (grey passes).

    In blue the grey needle is bright over a dark fundus, but veins are darker still (10–20 levels), and a
    vein edge under the faint tip moved its half crossing by up to 6 px. From retina to vein red falls
    5–10× as much as blue, and from needle to retina red rises (the needle is grey, the fundus red):
    subtracting a fifth of red mostly nulls the veins and raises the needle's contrast. On 401 tips over
    vein edges at navigation height the error's max went 5.75 → 1.18 px (p95 1.01 → 0.63).
    """
    if image.ndim == 2:
        return np.ascontiguousarray(image, dtype=np.float32)
    blue = image[:, :, 0].astype(np.float32)
    return np.ascontiguousarray(blue - VEIN_NULLING_RED * image[:, :, 2].astype(np.float32) + VEIN_NULLING_OFFSET)


def _backward(innovation: Array, axis_uv: tuple[float, float] | None) -> bool:
    """Whether a jump points mostly back along the needle (against the tip-ward image axis)."""
    if axis_uv is None:
        return False
    along = float(innovation[0] * axis_uv[0] + innovation[1] * axis_uv[1])
    return along < -0.5 * float(np.hypot(*innovation))


def _measurement_sd(edge_sigma_px: float, contrast: float, noise: float, width_px: float) -> float:
    """Standard deviation (px) of one frame's tip: worse with a soft edge, low contrast and defocus."""
    sigma = edge_sigma_px if edge_sigma_px > 0 else FALLBACK_EDGE_SIGMA_PX
    edge_sd = EDGE_SD_PER_SIGMA * sigma * TYPICAL_CONTRAST_TO_NOISE * noise / max(contrast, 1e-6)
    return max(MEASURED_SD_FLOOR_PX, edge_sd) + DEFOCUS_SD_PER_WIDTH2 * max(width_px - FOCUSED_WIDTH_PX, 0.0) ** 2


def _ridge_width(roi: FloatImage, origin: Array, axis: Array) -> float:
    """Equivalent width (area over peak, px) of the needle body's profile across it: a defocus measure.

    A Gaussian-blurred bar of half width r has 2r / erf(r / (√2 σ)): ≈ 2r in focus, ≈ 2.5 σ when σ ≫ r.
    """
    profile = sample_strip(roi, origin, axis, _WIDTH_S_PX, _WIDTH_T_PX).mean(axis=1)
    height = profile - median_of(np.concatenate([profile[:4], profile[-4:]]))
    centre = int(np.argmax(height[6:-6])) + 6
    peak = float(height[centre - 1:centre + 2].mean())
    if peak <= 1e-3:
        return float(_WIDTH_T_PX.shape[0])
    return float(np.clip(height[4:-4], 0.0, None).sum() / peak)


def _fit_edge(height: NDArray[np.float32], crossing: float, defocused: bool = False) -> tuple[float, float]:
    """Refine the tip index by fitting a blurred end of a tapering ridge around a first crossing; and σ.

    Model: h(s) = c + (a + b·(s − s0))·Φ((s0 − s)/σ), least squares for (a, b, c) on a grid of (s0, σ) —
    coarse, then fine around the best — and a parabola through the best s0 and its neighbours. Falls back
    to the crossing (σ = −1) when the fit is degenerate (no positive ridge behind the end). Defocused, the
    tip's own step a is near zero (a thin tip blurred wide) and the coarse grid reaches further ahead.
    """
    n = height.shape[0]
    coarse = _DEFOCUSED_SHIFTS_PX if defocused else _COARSE_SHIFTS_PX
    lo, hi = max(int(crossing) - 20, 0), min(int(crossing) + (_DEFOCUSED_AHEAD_PX if defocused else _AHEAD_PX), n)
    if hi - lo < 12:
        return crossing, -1.0
    s = np.arange(lo, hi, dtype=np.float64)
    y = height[lo:hi].astype(np.float64)
    resid, coef = edge_residuals(s, y, crossing + coarse, _SIGMAS_PX[_COARSE_SIGMA_INDEX])
    k, j = np.unravel_index(int(np.argmin(resid)), resid.shape)
    if coef[k, j, 0] + coef[k, j, 1] * (s[0] - crossing - coarse[k]) <= 0:  # the ridge at the window's back
        return crossing, -1.0
    centre = crossing + float(coarse[k])
    at = int(_COARSE_SIGMA_INDEX[j])  # the fine pass tries its neighbours on the full σ grid
    sigmas = _SIGMAS_PX[max(at - 1, 0):at + 2]
    shifts = centre + _FINE_SHIFTS_PX
    resid, _ = edge_residuals(s, y, shifts, sigmas)
    k, j = np.unravel_index(int(np.argmin(resid)), resid.shape)
    best = float(shifts[k])
    if 0 < k < len(shifts) - 1:
        left, mid, right = resid[k - 1, j], resid[k, j], resid[k + 1, j]
        denom = left - 2.0 * mid + right
        if denom > 0:
            step_px = float(_FINE_SHIFTS_PX[1] - _FINE_SHIFTS_PX[0])
            best += float(np.clip(0.5 * (left - right) / denom, -0.5, 0.5)) * step_px
    return best, float(sigmas[j])


def _half_crossing(height: NDArray[np.float32], prior_index: int, fraction: float) -> tuple[float, float] | None:
    """Sub-pixel index where the ridge height first falls below `fraction` of its body level; and that level.

    The body level is the median height 10–30 samples behind the crossing's first guess (the prior).
    """
    n = height.shape[0]
    body = height[max(prior_index - 30, 0):max(prior_index - 8, 1)]
    if body.size < 5:
        return None
    level = median_of(np.ascontiguousarray(body))
    if level <= 0:
        return None
    thresh = fraction * level
    start = max(prior_index - 10, 1)
    # The first falling edge at or after the start: a sample above the threshold, then one below. A dip
    # already under way at the start (a vein or shadow under the body) is passed over, not taken for the
    # edge: a line through two samples that are both below crosses the threshold elsewhere, even far past
    # the strip. With no falling edge ahead, the height fell before the start: the edge behind it.
    below = height < thresh
    falling = np.nonzero(below[start:] & ~below[start - 1:-1])[0]
    if falling.size:
        i = start + int(falling[0])
    else:
        if not below[start:].any():
            return None
        i = start
        while i > 0 and below[i - 1]:
            i -= 1
    if i == 0 or i >= n:
        return None
    a, b = float(height[i - 1]), float(height[i])
    frac = (a - thresh) / (a - b) if a != b else 0.0
    return (i - 1) + frac, level
