"""The simulator's TRUE microscope camera: an orthographic top-down projection with a shallow focus.

This is ground truth. The executive never imports it: it receives only the camera info (resolution,
px/mm prior) and calibrates the rest. Conventions: u = cx + x·px_per_m, v = cy − y·px_per_m with the view
centre (cx, cy) on the world origin; the focal plane lies at `focal_plane_z_m`, and blur grows outside
±depth_of_field/2 by `defocus_sigma_px_per_mm` (Gaussian sigma in pixels per millimetre of defocus).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rvc_bt.errors import UsageError

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CameraModel:
    """Orthographic microscope camera looking straight down (-Z) at the retina."""

    width_px: int = 640
    height_px: int = 480
    px_per_mm: float = 136.33
    focal_plane_z_m: float = 0.0
    depth_of_field_m: float = 150e-6
    defocus_sigma_px_per_mm: float = 3.2
    max_defocus_sigma_px: float = 16.0
    base_sigma_px: float = 0.45

    def __post_init__(self) -> None:
        if self.width_px <= 0 or self.height_px <= 0:
            raise UsageError(f"CameraModel: resolution must be positive, got {self.width_px}x{self.height_px}")
        if self.px_per_mm <= 0:
            raise UsageError(f"CameraModel: px_per_mm must be positive, got {self.px_per_mm}")

    @property
    def px_per_m(self) -> float:
        """Image scale in pixels per metre."""
        return self.px_per_mm * 1e3

    @property
    def centre_px(self) -> tuple[float, float]:
        """Pixel (cx, cy) onto which the world origin projects: the centre of the image."""
        return (self.width_px - 1) / 2.0, (self.height_px - 1) / 2.0

    def project(self, points_m: NDArray[np.floating]) -> FloatArray:
        """Map world points (..., 3) or (..., 2) to pixel coordinates (..., 2) as (u, v) floats."""
        pts = np.asarray(points_m, dtype=np.float64)
        if pts.shape[-1] not in (2, 3):
            raise UsageError(f"CameraModel.project: points must end in 2 or 3 coordinates, got {pts.shape}")
        cx, cy = self.centre_px
        uv = np.empty((*pts.shape[:-1], 2), dtype=np.float64)
        uv[..., 0] = cx + pts[..., 0] * self.px_per_m
        uv[..., 1] = cy - pts[..., 1] * self.px_per_m
        return uv

    def project_xy(self, x_m: float, y_m: float) -> tuple[float, float]:
        """`project` of one world point given as floats (the renderer's per-piece geometry, without arrays)."""
        cx, cy = self.centre_px
        return cx + x_m * self.px_per_m, cy - y_m * self.px_per_m

    def unproject(self, uv_px: NDArray[np.floating], z_m: float = 0.0) -> FloatArray:
        """Map pixels (..., 2) back to world points (..., 3) on the plane Z = z_m."""
        uv = np.asarray(uv_px, dtype=np.float64)
        if uv.shape[-1] != 2:
            raise UsageError(f"CameraModel.unproject: pixels must end in 2 coordinates, got {uv.shape}")
        cx, cy = self.centre_px
        out = np.empty((*uv.shape[:-1], 3), dtype=np.float64)
        out[..., 0] = (uv[..., 0] - cx) / self.px_per_m
        out[..., 1] = (cy - uv[..., 1]) / self.px_per_m
        out[..., 2] = z_m
        return out

    def defocus_sigma_px(self, z_m: NDArray[np.floating] | float) -> NDArray[np.float64]:
        """Gaussian blur sigma (px) of a point at height z: base blur inside the depth of field, growing outside."""
        excess_m = np.maximum(np.abs(np.asarray(z_m, dtype=np.float64) - self.focal_plane_z_m)
                              - self.depth_of_field_m / 2.0, 0.0)
        sigma = self.base_sigma_px + excess_m * 1e3 * self.defocus_sigma_px_per_mm
        return np.minimum(sigma, self.max_defocus_sigma_px)

    def contains_px(self, uv_px: NDArray[np.floating], margin_px: float = 0.0) -> NDArray[np.bool_]:
        """True where pixels lie inside the image, at least `margin_px` from every border."""
        uv = np.asarray(uv_px, dtype=np.float64)
        return ((uv[..., 0] >= margin_px) & (uv[..., 0] <= self.width_px - 1 - margin_px)
                & (uv[..., 1] >= margin_px) & (uv[..., 1] <= self.height_px - 1 - margin_px))
