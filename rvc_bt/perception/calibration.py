"""The camera–robot calibration: an affine map from robot-frame XY (m) to image pixels, fitted and stored.

`CameraRobotCalibration.fit` solves uv = A·[x, y, 1] by least squares from tip positions the robot
reports (kinematics) and the tip pixels the tracker found; `residual_px` says how well it fits. The file
records the camera size and px/mm it was made with; `load` refuses a file whose camera differs (or one
that is not a calibration at all) with an error naming the file and both values. The camera info's
px/mm gives `prior`, the map to use before any calibration exists.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from rvc_bt.errors import UsageError

FORMAT = "rvc-bt/camera-robot-calibration"
VERSION = 1
PX_PER_MM_TOLERANCE = 1e-6  # relative


@dataclass(frozen=True)
class CameraRobotCalibration:
    """uv_px = matrix @ [x_m, y_m, 1] for points at the working height, and the camera it belongs to."""

    matrix: tuple[tuple[float, float, float], tuple[float, float, float]]
    width_px: int
    height_px: int
    px_per_mm: float
    residual_px: float = math.nan  # RMS over the fitted points (nan for a prior)
    max_residual_px: float = math.nan
    points: int = 0
    working_height_m: float = math.nan
    created_s: float = 0.0

    @property
    def a(self) -> NDArray[np.float64]:
        return np.asarray(self.matrix, dtype=np.float64)

    @staticmethod
    def prior(width_px: int, height_px: int, px_per_mm: float) -> CameraRobotCalibration:
        """The nominal top-down map from the camera info: world origin at the image centre, +Y up."""
        if width_px <= 0 or height_px <= 0 or not (math.isfinite(px_per_mm) and px_per_mm > 0):
            raise UsageError(f"calibration prior: need a positive camera size and px/mm, got "
                             f"{width_px}x{height_px} at {px_per_mm} px/mm")
        s = px_per_mm * 1e3
        cx, cy = (width_px - 1) / 2.0, (height_px - 1) / 2.0
        return CameraRobotCalibration(((s, 0.0, cx), (0.0, -s, cy)), width_px, height_px, px_per_mm)

    @staticmethod
    def fit(xy_m: NDArray[np.float64], uv_px: NDArray[np.float64], width_px: int, height_px: int,
            px_per_mm: float, working_height_m: float = math.nan) -> CameraRobotCalibration:
        """Least-squares affine map from N ≥ 3 non-collinear robot XY points to their pixels."""
        xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
        uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
        if xy.shape != uv.shape or xy.shape[0] < 3:
            raise UsageError(f"calibration fit: need >= 3 matching points, got {xy.shape[0]} XY and "
                             f"{uv.shape[0]} pixels")
        if not (np.all(np.isfinite(xy)) and np.all(np.isfinite(uv))):
            raise UsageError("calibration fit: points contain NaN or inf")
        design = np.column_stack([xy, np.ones(xy.shape[0])])
        spread = xy - xy.mean(axis=0)
        if np.linalg.matrix_rank(spread, tol=1e-9) < 2:
            raise UsageError("calibration fit: the robot points are collinear; use a 2-D pattern")
        coef, *_ = np.linalg.lstsq(design, uv, rcond=None)  # (3, 2)
        residuals = np.linalg.norm(design @ coef - uv, axis=1)
        matrix = coef.T
        return CameraRobotCalibration(
            (tuple(float(v) for v in matrix[0]), tuple(float(v) for v in matrix[1])),  # type: ignore[arg-type]
            int(width_px), int(height_px), float(px_per_mm),
            residual_px=float(np.sqrt(np.mean(residuals ** 2))), max_residual_px=float(residuals.max()),
            points=int(xy.shape[0]), working_height_m=float(working_height_m), created_s=time.time())

    def project(self, xy_m: NDArray[np.float64]) -> NDArray[np.float64]:
        """Robot XY (..., 2) or XYZ (..., 3; Z ignored: the microscope is orthographic) → pixels (..., 2)."""
        pts = np.asarray(xy_m, dtype=np.float64)[..., :2]
        a = self.a
        return np.asarray(pts @ a[:, :2].T + a[:, 2], dtype=np.float64)

    def unproject(self, uv_px: NDArray[np.float64]) -> NDArray[np.float64]:
        """Pixels (..., 2) → robot XY (..., 2) (inverse of the affine map)."""
        a = self.a
        inv = np.linalg.inv(a[:, :2])
        return np.asarray((np.asarray(uv_px, dtype=np.float64) - a[:, 2]) @ inv.T, dtype=np.float64)

    def direction(self, dxy: NDArray[np.float64]) -> tuple[float, float]:
        """A robot-frame XY direction (or XYZ, Z ignored) as a unit image direction (du, dv)."""
        d = self.a[:, :2] @ np.asarray(dxy, dtype=np.float64)[:2]
        n = float(np.linalg.norm(d))
        return (float(d[0] / n), float(d[1] / n)) if n > 1e-12 else (1.0, 0.0)

    def check_camera(self, width_px: int, height_px: int, px_per_mm: float, source: str = "calibration") -> None:
        """Raise UsageError unless this calibration was made for a camera of this size and scale."""
        if (self.width_px, self.height_px) != (int(width_px), int(height_px)):
            raise UsageError(f"{source}: made for a {self.width_px}x{self.height_px} camera, but the camera is "
                             f"{width_px}x{height_px}; recalibrate (rvc-bt calibrate)")
        if abs(self.px_per_mm - px_per_mm) > PX_PER_MM_TOLERANCE * max(abs(px_per_mm), 1.0):
            raise UsageError(f"{source}: made at {self.px_per_mm} px/mm, but the camera reports {px_per_mm} px/mm; "
                             f"recalibrate (rvc-bt calibrate)")

    def to_json(self) -> dict[str, object]:
        return {"format": FORMAT, "version": VERSION, "matrix": [list(r) for r in self.matrix],
                "camera": {"width_px": self.width_px, "height_px": self.height_px, "px_per_mm": self.px_per_mm},
                "residual_px": _finite_or_none(self.residual_px),
                "max_residual_px": _finite_or_none(self.max_residual_px),
                "points": self.points, "working_height_m": _finite_or_none(self.working_height_m),
                "created_s": self.created_s}

    def save(self, path: str | Path) -> None:
        """Write the calibration as JSON (creates parent folders)."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(self.to_json(), indent=2) + "\n")

    @staticmethod
    def load(path: str | Path, width_px: int | None = None, height_px: int | None = None,
             px_per_mm: float | None = None) -> CameraRobotCalibration:
        """Read a calibration file; with a camera given, refuse one made for another size or scale."""
        p = Path(path)
        try:
            doc = json.loads(p.read_text())
        except FileNotFoundError:
            raise UsageError(f"{p}: calibration file not found; run rvc-bt calibrate --out {p}") from None
        except (OSError, ValueError) as exc:  # ValueError: not JSON, or not UTF-8 text
            raise UsageError(f"{p}: not a readable JSON calibration file: {exc}") from None
        try:
            if doc.get("format") != FORMAT or doc.get("version") != VERSION:
                raise UsageError(f"{p}: expected format {FORMAT!r} version {VERSION}, got "
                                 f"{doc.get('format')!r} version {doc.get('version')!r}")
            m = np.asarray(doc["matrix"], dtype=np.float64)
            cam = doc["camera"]
            cal = CameraRobotCalibration(
                (tuple(float(v) for v in m[0]), tuple(float(v) for v in m[1])),  # type: ignore[arg-type]
                int(cam["width_px"]), int(cam["height_px"]), float(cam["px_per_mm"]),
                residual_px=_nan_if_none(doc.get("residual_px")),
                max_residual_px=_nan_if_none(doc.get("max_residual_px")), points=int(doc.get("points", 0)),
                working_height_m=_nan_if_none(doc.get("working_height_m")),
                created_s=float(doc.get("created_s", 0.0)))
        except UsageError:
            raise
        except (KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
            raise UsageError(f"{p}: malformed calibration file ({type(exc).__name__}: {exc})") from None
        if m.shape != (2, 3) or not np.all(np.isfinite(m)) or abs(np.linalg.det(m[:, :2])) < 1e-9:
            raise UsageError(f"{p}: calibration matrix must be a finite, invertible 2x3 map, got {m.tolist()}")
        if width_px is not None and height_px is not None and px_per_mm is not None:
            cal.check_camera(width_px, height_px, px_per_mm, source=str(p))
        return cal


def _finite_or_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _nan_if_none(value: object) -> float:
    return math.nan if value is None else float(value)  # type: ignore[arg-type]
