"""The simulated microscope: renders an eye scene with the needle, its shadow and the sensor, in ~ms a frame.

`MicroscopeRenderer(scene)` precomputes the static retina (texture + veins), the vignette and a noise
bank; `render(needle, frame_index, retina_offset_m)` then takes the (possibly shifted) retina under the
vignette, presses in an indentation, darkens the needle's soft shadow, composites the shaded,
depth-of-field-blurred needle in a small ROI (its light through the same vignette), and applies the
illumination drift and sensor noise in one pass. Output is BGR uint8, deterministic for
(scene, frame_index, inputs).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from rvc_bt.errors import UsageError
from sim.noise import NoiseBank, illumination_gain, mix_hash
from sim.render_fundus import build_background, build_illumination
from sim.render_kernels import shade_needle, shade_shadow
from sim.render_tube import BlurLaw, TubePiece, TubeRaster, clip_segment, render_bands
from sim.scene import EyeScene

MARGIN_PX = 64  # eye shifts up to this many pixels (~0.47 mm) are a cheap crop; beyond, a warp
SUBPIXEL_PHASES = 4  # eye shifts are rounded to 1/4 px
LUMEN_HIDDEN_M = 45e-6
INDENT_SCALE_M = 2e-6  # dimple strength 1.5·(1 − exp(−depth/scale))
INDENT_WIDEN = 6.0  # dimple radius 1.3 r + this × depth, at most 1.9 r (it stays on the vein)
INDENT_DARKEN = 0.6  # centre darkening per unit strength
SHAFT_SHADOW_PIECES = 1  # the retina's curvature bends the shaft's shadow by < 2 px: one piece will do
SHADOW_BASE_SIGMA_PX = 0.6
BOW_PIECES = 8  # a bowed tip segment is drawn as this many straight pieces
BOW_MIN_M = 1e-6  # below this lateral bow the tip segment is drawn straight (one piece)
BOW_TIP_EXPONENT = 3.0  # bow shape s³·sin(πs): the taper puts the bend near the tip


def _bow_shape_raw(s: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.asarray(s ** BOW_TIP_EXPONENT * np.sin(np.pi * s), np.float64)


_S_FINE = np.linspace(0.0, 1.0, 2001)
_BOW_PEAK = float(_bow_shape_raw(_S_FINE).max())


def _bow_shape(s: NDArray[np.float64]) -> NDArray[np.float64]:
    """Lateral bow along the tip segment, peak 1: 0 at the rigid elbow bend and at the pinned tip. The
    segment tapers to the tip (bending stiffness ∝ r⁴), so the bend concentrates toward the tip."""
    return _bow_shape_raw(s) / _BOW_PEAK


# ∫ w'(s)² ds of the bow shape: the arc-length excess of a bow of amplitude a over chord c is a²·J/(2c).
_BOW_J = float(np.trapezoid(np.gradient(_bow_shape(_S_FINE), _S_FINE) ** 2, _S_FINE))


def bow_points(elbow_m: NDArray[np.float64], tip_m: NDArray[np.float64], length_m: float | None,
               side: int) -> tuple[NDArray[np.float64], float]:
    """Points (BOW_PIECES+1, 3) of the tip segment bowed sideways to keep `length_m`, and the bow (m).

    A stuck tip with the elbow still descending shortens the elbow–tip chord c; a thin needle takes up
    the excess length L − c by buckling out of its vertical plane: amplitude a = sqrt(2c(L − c)/J).
    """
    chord = tip_m - elbow_m
    c = float(np.linalg.norm(chord))
    horiz = math.hypot(float(chord[0]), float(chord[1]))
    if length_m is None or c <= 0.0 or horiz < 1e-9 or length_m <= c:
        return np.stack([elbow_m, tip_m]), 0.0
    amp = math.sqrt(2.0 * c * (length_m - c) / _BOW_J)
    if amp < BOW_MIN_M:
        return np.stack([elbow_m, tip_m]), 0.0
    lateral = np.array([-chord[1] / horiz, chord[0] / horiz, 0.0]) * (1.0 if side >= 0 else -1.0)
    s = np.linspace(0.0, 1.0, BOW_PIECES + 1)
    pts = elbow_m[None, :] + s[:, None] * chord[None, :] + (amp * _bow_shape(s))[:, None] * lateral[None, :]
    return pts, amp


_BLOOD_BGR = np.array([30.0, 30.0, 110.0], np.float32)
_METAL_BGR = np.array([0.97, 0.98, 1.0], np.float32)
_warm = [False]  # the compiled loops' signatures are loaded once per process (MicroscopeRenderer._warm_up)


@dataclass(frozen=True)
class NeedleRenderState:
    """World points of the ACTUAL (deflected) needle and its contact state, as the renderer needs them."""

    holder_m: NDArray[np.float64]
    elbow_m: NDArray[np.float64]
    tip_m: NDArray[np.float64]
    shaft_radius_m: float = 55e-6
    tip_radius_m: float = 7.5e-6
    tip_in_lumen: bool = False
    # (vein index, x_m, y_m, depth_m): vein pressed down at (x, y) in the eye frame (as EyeScene queries).
    indentation: tuple[int, float, float, float] | None = None
    # Unloaded elbow→tip length. When the actual elbow–tip distance is shorter (the tip is stuck while the
    # elbow keeps coming down), the tip segment bows sideways to keep its length; None: always straight.
    tip_length_m: float | None = None
    bow_side: int = 1  # +1: bows to the left of the elbow→tip direction seen from above, -1: to the right


def _check_needle(needle: NeedleRenderState) -> None:
    """Raise UsageError unless the needle's points are finite 3-vectors and its radii positive."""
    for name in ("holder_m", "elbow_m", "tip_m"):
        p = np.asarray(getattr(needle, name), dtype=np.float64)
        if p.shape != (3,) or not (math.isfinite(p[0]) and math.isfinite(p[1]) and math.isfinite(p[2])):
            raise UsageError(f"NeedleRenderState.{name}: expected 3 finite numbers (m), got {p.tolist()!r}")
    if not (needle.shaft_radius_m > 0.0 and needle.tip_radius_m > 0.0):
        raise UsageError(f"NeedleRenderState: radii must be positive, got shaft {needle.shaft_radius_m} m, "
                         f"tip {needle.tip_radius_m} m")


# A world point (m) as plain floats: the chain's few points cost less as tuples than as NumPy arrays.
_Vec = tuple[float, float, float]
# (a, b, r_a, r_b, tipdist_a, tipdist_b): one straight world piece of the needle (MicroscopeRenderer._needle_chain)
_ChainPiece = tuple[_Vec, _Vec, float, float, float, float]


def _vec(p: NDArray[np.float64] | Sequence[float]) -> _Vec:
    return float(p[0]), float(p[1]), float(p[2])


def _lerp(a: _Vec, b: _Vec, t: float) -> _Vec:
    """a + t·(b − a), per coordinate."""
    return a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]), a[2] + t * (b[2] - a[2])


def _dist(a: _Vec, b: _Vec) -> float:
    dx, dy, dz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    return math.sqrt(dx * dx + dy * dy + dz * dz)


def _scene_key(needle: NeedleRenderState, offset: NDArray[np.float64]) -> tuple[object, ...]:
    """Everything the frame before illumination and noise depends on, exactly (bytes of the floats)."""
    return (np.asarray(needle.holder_m, np.float64).tobytes(), np.asarray(needle.elbow_m, np.float64).tobytes(),
            np.asarray(needle.tip_m, np.float64).tobytes(), float(needle.shaft_radius_m),
            float(needle.tip_radius_m), bool(needle.tip_in_lumen), needle.indentation, needle.tip_length_m,
            int(needle.bow_side), offset.tobytes())


class MicroscopeRenderer:
    """Renders frames of one scene; construct once per scene (~0.3 s), then `render` per frame."""

    def __init__(self, scene: EyeScene) -> None:
        self.scene = scene
        self.camera = scene.camera
        self._background = build_background(scene, MARGIN_PX)
        self._illumination = build_illumination(scene)
        look = scene.appearance
        self._noise = NoiseBank.build(self.camera.height_px, self.camera.width_px, look.noise_sigma,
                                      mix_hash(scene.seed, look.texture_seed, 7))
        self._phases: dict[tuple[int, int], NDArray[np.uint8]] = {(0, 0): self._background}
        # The still retina under the vignette: the scene of every frame without eye motion starts from it.
        self._lit_still = self._light(self._retina_view(None))
        self._clip_lo = (-MARGIN_PX, -MARGIN_PX)
        self._clip_hi = (self.camera.width_px + MARGIN_PX, self.camera.height_px + MARGIN_PX)
        # The last frame before illumination and noise, and the exact inputs it was drawn from: a needle
        # held still (waiting, holding in the lumen) needs only the sensor passes on it.
        self._scene_key: tuple[object, ...] | None = None
        self._scene_frame: NDArray[np.uint8] | None = None
        if not _warm[0]:
            self._warm_up()
            _warm[0] = True

    def _warm_up(self) -> None:
        """Load (or, after an install, compile) every compiled-loop signature a frame uses, once per process:
        a few synthetic needles (high and blurred, in focus, bowed, in the lumen), so that no frame of a
        trial waits for a compilation. Leaves no trace in what the renderer draws next."""
        for height_m, in_lumen, bow in ((0.6e-3, False, False), (0.0, True, False), (0.02e-3, False, True)):
            tip = np.array([0.3e-3, 0.1e-3, height_m])
            elbow = tip + np.array([-0.5e-3, -0.2e-3, 0.55e-3])
            holder = elbow + np.array([-2.0e-3, -0.8e-3, 2.5e-3])
            length = float(np.linalg.norm(tip - elbow)) * (1.02 if bow else 1.0)
            self.render(NeedleRenderState(holder_m=holder, elbow_m=elbow, tip_m=tip, tip_in_lumen=in_lumen,
                                          tip_length_m=length), 0)
        self._scene_key, self._scene_frame = None, None

    # --- public -----------------------------------------------------------------------------------------

    def background(self, retina_offset_m: NDArray[np.float64] | None = None) -> NDArray[np.uint8]:
        """The retina alone (no needle, illumination, noise), shifted by the eye offset."""
        view = self._retina_view(retina_offset_m)
        return view.copy()

    def _light(self, retina: NDArray[np.uint8]) -> NDArray[np.uint8]:
        """The retina as the vignetted illumination lights it (before the drift's gain and the sensor)."""
        return np.asarray(cv2.multiply(retina, self._illumination, scale=1.0 / 255.0), np.uint8)

    def _retina_view(self, retina_offset_m: NDArray[np.float64] | None) -> NDArray[np.uint8]:
        """The shifted retina: a view into a cached canvas for offsets within the margin, else a new warp."""
        cam = self.camera
        h, w = cam.height_px, cam.width_px
        dx_px, dy_px = self._offset_px(retina_offset_m)
        if dx_px == 0.0 and dy_px == 0.0:
            return self._background[MARGIN_PX:MARGIN_PX + h, MARGIN_PX:MARGIN_PX + w]
        # Content moves by +d: output pixel p shows canvas pixel p - d + margin. The fraction is rounded to
        # 1/SUBPIXEL_PHASES px (error <= 1 µm) so each frame is a crop of a cached, pre-shifted canvas.
        sx, sy = MARGIN_PX - dx_px, MARGIN_PX - dy_px
        qx, qy = round(sx * SUBPIXEL_PHASES), round(sy * SUBPIXEL_PHASES)
        ix, iy = qx // SUBPIXEL_PHASES, qy // SUBPIXEL_PHASES
        if not (0 <= ix <= 2 * MARGIN_PX - 1 and 0 <= iy <= 2 * MARGIN_PX - 1):
            # A large excursion: warp with mirrored borders (slower, still deterministic).
            m = np.array([[1.0, 0.0, sx], [0.0, 1.0, sy]])
            return np.asarray(cv2.warpAffine(self._background, m, (w, h),
                                             flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                             borderMode=cv2.BORDER_REFLECT), np.uint8)
        canvas = self._phase_canvas(qx % SUBPIXEL_PHASES, qy % SUBPIXEL_PHASES)
        return canvas[iy:iy + h, ix:ix + w]

    def _phase_canvas(self, phase_x: int, phase_y: int) -> NDArray[np.uint8]:
        """The background canvas resampled at a sub-pixel phase (built on first use, then cached)."""
        key = (phase_x, phase_y)
        canvas = self._phases.get(key)
        if canvas is None:
            m = np.array([[1.0, 0.0, phase_x / SUBPIXEL_PHASES], [0.0, 1.0, phase_y / SUBPIXEL_PHASES]])
            size = (self._background.shape[1], self._background.shape[0])
            canvas = np.asarray(cv2.warpAffine(self._background, m, size,
                                               flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                                               borderMode=cv2.BORDER_REPLICATE), np.uint8)
            self._phases[key] = canvas
        return canvas

    def render(self, needle: NeedleRenderState, frame_index: int,
               retina_offset_m: NDArray[np.float64] | None = None,
               out: NDArray[np.uint8] | None = None) -> NDArray[np.uint8]:
        """Render one (H, W, 3) uint8 BGR frame of the needle over the (offset) retina; into `out` (a
        writable C-contiguous image of that shape, e.g. a frame's payload buffer) when given."""
        offset = self._check_offset(retina_offset_m)
        _check_needle(needle)
        key = _scene_key(needle, offset)
        scene = self._scene_frame
        if scene is None or key != self._scene_key:
            still = not offset.any()
            scene = self._lit_still.copy() if still else self._light(self._retina_view(offset))
            if needle.indentation is not None:
                self._draw_indentation(scene, needle, offset)
            chain = self._needle_chain(needle)  # shared by the shadow and the needle
            shadow_layer = self._shadow_layer(chain, offset)
            if shadow_layer is not None:
                self._composite(scene, *shadow_layer, over=False)
            needle_layer = self._needle_layer(chain, needle.tip_in_lumen)
            if needle_layer is not None:
                self._composite(scene, *needle_layer, over=True)
            self._scene_key, self._scene_frame = key, scene
        return self._noise.expose(scene, illumination_gain(self.scene.appearance, frame_index), frame_index, out)

    # --- helpers ----------------------------------------------------------------------------------------

    @staticmethod
    def _check_offset(retina_offset_m: NDArray[np.float64] | None) -> NDArray[np.float64]:
        if retina_offset_m is None:
            return np.zeros(3)
        off = np.asarray(retina_offset_m, dtype=np.float64).reshape(-1)
        if off.shape not in ((2,), (3,)) or not np.all(np.isfinite(off)):
            raise UsageError(f"render: retina_offset_m must be 2 or 3 finite numbers (m), got {retina_offset_m!r}")
        return np.concatenate([off, np.zeros(3 - off.shape[0])])

    def _offset_px(self, retina_offset_m: NDArray[np.float64] | None) -> tuple[float, float]:
        if retina_offset_m is None:
            return 0.0, 0.0
        s = self.camera.px_per_m
        return float(retina_offset_m[0]) * s, -float(retina_offset_m[1]) * s

    def _retina_z(self, x_m: float, y_m: float, offset: NDArray[np.float64]) -> float:
        """Height of the moved retina below the world point (x, y)."""
        return float(self.scene.eye.retina_height_m(x_m - float(offset[0]), y_m - float(offset[1]))) + float(offset[2])

    def _needle_chain(self, needle: NeedleRenderState) -> list[_ChainPiece]:
        """(a, b, r_a, r_b, tipdist_a, tipdist_b) world pieces: the shaft clipped to the view, then the tip."""
        holder, elbow, tip = _vec(needle.holder_m), _vec(needle.elbow_m), _vec(needle.tip_m)
        tip_len, shaft_len = _dist(elbow, tip), _dist(holder, elbow)
        chain: list[_ChainPiece] = []
        span = clip_segment(self.camera.project_xy(holder[0], holder[1]), self.camera.project_xy(elbow[0], elbow[1]),
                            self._clip_lo, self._clip_hi)
        if span is not None and span[1] > span[0]:
            a, b = _lerp(holder, elbow, span[0]), _lerp(holder, elbow, span[1])
            da = tip_len + (1.0 - span[0]) * shaft_len
            db = tip_len + (1.0 - span[1]) * shaft_len
            chain.append((a, b, needle.shaft_radius_m, needle.shaft_radius_m, da, db))
        pts: list[_Vec] = [elbow, tip]
        if needle.tip_length_m is not None and needle.tip_length_m > tip_len:  # it may bow (bow_points decides)
            bowed, _ = bow_points(np.array(elbow), np.array(tip), needle.tip_length_m, needle.bow_side)
            pts = [_vec(p) for p in bowed]
        n = len(pts) - 1
        seg = [_dist(pts[i], pts[i + 1]) for i in range(n)]
        left = tip_len if n == 1 else float(sum(seg))  # arc length from each point to the tip
        for i in range(n):
            ra = needle.shaft_radius_m + (i / n) * (needle.tip_radius_m - needle.shaft_radius_m)
            rb = needle.shaft_radius_m + ((i + 1) / n) * (needle.tip_radius_m - needle.shaft_radius_m)
            chain.append((pts[i], pts[i + 1], ra, rb, left, max(left - seg[i], 0.0) if i < n - 1 else 0.0))
            left -= seg[i]
        return chain

    def _needle_layer(self, chain: list[_ChainPiece], in_lumen: bool) -> tuple[NDArray[np.uint8], int, int] | None:
        """The needle as a premultiplied BGRA uint8 layer (layer, x0, y0), or None when out of view."""
        cam = self.camera
        s = cam.px_per_m
        pieces = []
        for a, b, ra, rb, da, db in chain:
            # A steep cylinder sends less of the coaxial light back into the objective: darker shaft.
            cos_tilt = math.hypot(b[0] - a[0], b[1] - a[1]) / max(_dist(a, b), 1e-12)
            pieces.append(TubePiece(cam.project_xy(a[0], a[1]), cam.project_xy(b[0], b[1]), ra * s, rb * s, a[2],
                                    b[2], da, db, cap0=True, cap1=db > 0.0, tone=0.55 + 0.45 * cos_tilt))
        law = BlurLaw(cam.base_sigma_px, cam.defocus_sigma_px_per_mm * 1e3, cam.focal_plane_z_m,
                      cam.depth_of_field_m / 2.0, cam.max_defocus_sigma_px)
        brightness = self.scene.appearance.needle_brightness

        def shade(ras: TubeRaster, weight: NDArray[np.float32]) -> NDArray[np.float32]:
            return shade_needle(ras.coverage, ras.lateral, ras.tone, ras.aux, weight, brightness, _METAL_BGR,
                                in_lumen, LUMEN_HIDDEN_M, _BLOOD_BGR)

        return render_bands(pieces, law, shade, self._clip_lo, self._clip_hi)

    def _shadow_layer(self, chain: list[_ChainPiece],
                      offset: NDArray[np.float64]) -> tuple[NDArray[np.uint8], int, int] | None:
        """The needle's soft shadow as a 1-channel darkening layer (layer, x0, y0), or None when too faint."""
        look, cam = self.scene.appearance, self.camera
        s = cam.px_per_m
        light_x, light_y = (float(v) for v in look.light_offset_per_height)
        pieces = []
        for a, b, ra, rb, _, db in chain:
            n_sub = SHAFT_SHADOW_PIECES if db > 0.0 else 1
            ts = [i / n_sub for i in range(n_sub)] + [1.0]
            pts = [_lerp(a, b, t) for t in ts]
            rads = [ra + t * (rb - ra) for t in ts]
            heights = [max(p[2] - self._retina_z(p[0], p[1], offset), 0.0) for p in pts]
            strength = [look.shadow_strength * math.exp(-h / look.shadow_decay_height_m) for h in heights]
            if max(strength) < 0.02:
                continue
            uv = [cam.project_xy(p[0] + h * light_x, p[1] + h * light_y) for p, h in zip(pts, heights, strict=True)]
            for i in range(n_sub):
                pieces.append(TubePiece(uv[i], uv[i + 1], rads[i] * s, rads[i + 1] * s, heights[i], heights[i + 1],
                                        strength[i], strength[i + 1],
                                        cap0=True, cap1=not (db == 0.0 and i == n_sub - 1)))
        if not pieces:
            return None
        law = BlurLaw(SHADOW_BASE_SIGMA_PX, look.shadow_sigma_px_per_mm * 1e3, 0.0, 0.0, cam.max_defocus_sigma_px)

        def shade(ras: TubeRaster, weight: NDArray[np.float32]) -> NDArray[np.float32]:
            # aux carries the shadow strength, interpolated along each piece; in grey levels like the needle.
            return shade_shadow(ras.coverage, ras.aux, weight)

        return render_bands(pieces, law, shade, self._clip_lo, self._clip_hi)

    def _draw_indentation(self, frame: NDArray[np.uint8], needle: NeedleRenderState,
                          offset: NDArray[np.float64]) -> None:
        assert needle.indentation is not None
        index, x_m, y_m, depth_m = needle.indentation
        if not 0 <= index < len(self.scene.veins):
            raise UsageError(f"render: indentation vein index {index} outside 0..{len(self.scene.veins) - 1}")
        # Saturating: a few micrometres of dimple already read (the wall stretches thin and darkens).
        strength = 1.5 * (1.0 - math.exp(-max(depth_m, 0.0) / INDENT_SCALE_M))
        if strength <= 0.0:
            return
        cam = self.camera
        _, r_m, _ = self.scene.veins[index].closest(np.array([x_m, y_m]))
        radius_px = (1.3 * r_m + min(INDENT_WIDEN * depth_m, 0.6 * r_m)) * cam.px_per_m
        u, v = cam.project(np.array([x_m + offset[0], y_m + offset[1]]))
        half = math.ceil(2.2 * radius_px) + 2
        x0, y0 = round(u) - half, round(v) - half
        size = 2 * half + 1
        gy, gx = np.mgrid[y0:y0 + size, x0:x0 + size].astype(np.float32)
        rho = np.sqrt((gx - u) ** 2 + (gy - v) ** 2) / np.float32(radius_px)
        darken = 1.0 - INDENT_DARKEN * strength * np.exp(-(rho ** 2) * 1.5)
        ring = 0.14 * strength * np.exp(-(((rho - 1.2) / 0.15) ** 2))
        fx0, fy0 = max(x0, 0), max(y0, 0)
        fx1, fy1 = min(x0 + size, cam.width_px), min(y0 + size, cam.height_px)
        if fx1 <= fx0 or fy1 <= fy0:
            return
        sl = (slice(fy0 - y0, fy1 - y0), slice(fx0 - x0, fx1 - x0))
        roi = frame[fy0:fy1, fx0:fx1].astype(np.float32)
        light = self._illumination[fy0:fy1, fx0:fx1].astype(np.float32)  # the frame is lit: white is `light`
        roi = roi * darken[sl][..., None] + ring[sl][..., None] * (light - roi) * 0.6
        frame[fy0:fy1, fx0:fx1] = np.clip(roi + 0.5, 0, 255).astype(np.uint8)

    def _composite(self, frame: NDArray[np.uint8], layer: NDArray[np.uint8], x0: int, y0: int,
                   over: bool) -> None:
        """Blend a layer into the frame: `over` premultiplies BGRA over it, else darkens by a 1-channel layer."""
        cam = self.camera
        h, w = layer.shape[:2]
        fx0, fy0 = max(x0, 0), max(y0, 0)
        fx1, fy1 = min(x0 + w, cam.width_px), min(y0 + h, cam.height_px)
        if fx1 <= fx0 or fy1 <= fy0:
            return
        sub = layer[fy0 - y0:fy1 - y0, fx0 - x0:fx1 - x0]
        roi = frame[fy0:fy1, fx0:fx1]
        # Saturating uint8 arithmetic (OpenCV SIMD): error below one grey level, several times faster.
        # (cv2.split/merge are ~10x slower than these colour conversions on strided views.)
        keep = cv2.bitwise_not(cv2.extractChannel(sub, 3) if over else np.ascontiguousarray(sub[..., 0]))
        # In place when each row of the frame's ROI view is packed (its rows strided, as a crop of a C-ordered
        # frame is): OpenCV writes the blend into the view, so no blended copy is assigned. Else (a frame of
        # another layout, which OpenCV refuses as a destination) the blend is made apart and copied in.
        dst = roi if roi.strides[1:] == (roi.shape[2], 1) else None
        blended = cv2.multiply(roi, cv2.cvtColor(keep, cv2.COLOR_GRAY2BGR), dst=dst, scale=1.0 / 255.0)
        if over:  # the frame is lit: the needle's light comes through the same vignette
            light = self._illumination[fy0:fy1, fx0:fx1]
            blended = cv2.add(blended, cv2.multiply(cv2.cvtColor(sub, cv2.COLOR_BGRA2BGR), light, scale=1.0 / 255.0),
                              dst=blended)
        if blended is not roi:
            roi[...] = blended
