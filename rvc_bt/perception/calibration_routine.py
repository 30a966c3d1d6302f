"""The calibration procedure: move the tip through a small grid at working height, localize it, fit the map.

`CalibrationRoutine` is a tick-driven procedure (one `tick` per control step, never blocking) so a tree
skill and `rvc-bt calibrate` run the same code: it asks the MPC to reach each grid point on the plane
Z = working height, lets the needle settle, averages the tracker's tip over a few frames, pairs it with the
kinematic tip XY, and at the end fits `CameraRobotCalibration`. The tracker's prior comes from the camera
info's px/mm (`CameraRobotCalibration.prior`) mapped from the kinematic tip.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from rvc_bt.control.mpc import MotionRequest, RcmMpc
from rvc_bt.control.path_constraint import PathConstraint
from rvc_bt.errors import UsageError
from rvc_bt.perception.calibration import CameraRobotCalibration
from rvc_bt.perception.tip_tracker import TipPrior, TipTracker

Array = NDArray[np.float64]


@dataclass(frozen=True)
class CalibrationSettings:
    """Pattern (metres), speed, settling and averaging of the calibration procedure."""

    working_height_m: float = 0.3e-3
    half_extent_m: float = 0.8e-3
    grid: int = 3  # grid x grid points
    centre_m: tuple[float, float] = (0.2e-3, 0.0)
    speed_m_s: float = 2e-3
    reach_tolerance_m: float = 5e-6  # the pairs use the kinematic tip, so reaching exactly is not needed
    settle_steps: int = 6
    frames_per_point: int = 8
    min_confidence: float = 0.5
    max_steps_per_point: int = 600

    def __post_init__(self) -> None:
        if self.grid < 2 or self.frames_per_point < 1 or self.half_extent_m <= 0:
            raise UsageError(f"CalibrationSettings: grid >= 2, frames_per_point >= 1, half_extent_m > 0; got "
                             f"{self.grid}, {self.frames_per_point}, {self.half_extent_m}")

    def points_m(self) -> Array:
        """The grid's tip targets (N, 3) on the working plane, visited in a serpentine."""
        offsets = np.linspace(-self.half_extent_m, self.half_extent_m, self.grid)
        rows = []
        for i, dy in enumerate(offsets[::-1]):
            xs = offsets if i % 2 == 0 else offsets[::-1]
            rows += [(self.centre_m[0] + dx, self.centre_m[1] + dy, self.working_height_m) for dx in xs]
        return np.asarray(rows, dtype=np.float64)


class _Phase(enum.Enum):
    MOVE = "move"
    SETTLE = "settle"
    MEASURE = "measure"
    DONE = "done"
    FAILED = "failed"


@dataclass
class CalibrationProgress:
    """Pairs gathered so far (kinematic XY, tip pixel) and what went wrong, if anything."""

    xy_m: list[tuple[float, float]] = field(default_factory=list)
    uv_px: list[tuple[float, float]] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    message: str = ""


class CalibrationRoutine:
    """One calibration run; call `tick(q, dq_now, image)` every control step until `finished`."""

    def __init__(self, mpc: RcmMpc, camera_width_px: int, camera_height_px: int, camera_px_per_mm: float,
                 settings: CalibrationSettings | None = None, tracker: TipTracker | None = None) -> None:
        self.mpc = mpc
        self.settings = settings or CalibrationSettings()
        self.tracker = tracker or TipTracker()
        self.camera = (int(camera_width_px), int(camera_height_px), float(camera_px_per_mm))
        self.prior = CameraRobotCalibration.prior(*self.camera)
        self.targets = self.settings.points_m()
        self.progress = CalibrationProgress()
        self.result: CameraRobotCalibration | None = None
        self._index = 0
        self._phase = _Phase.MOVE
        self._count = 0
        self._samples: list[tuple[float, float]] = []
        self._xy: list[Array] = []

    @property
    def finished(self) -> bool:
        return self._phase in (_Phase.DONE, _Phase.FAILED)

    @property
    def failed(self) -> bool:
        return self._phase is _Phase.FAILED

    def tick(self, q: Array, dq_now: Array, image_bgr: NDArray[np.uint8] | None) -> Array:
        """Advance one control step; returns the joint velocity to command (zero once finished)."""
        zero = np.zeros(self.mpc.robot.nq)
        if self.finished:
            return zero
        s = self.settings
        target = self.targets[self._index]
        kin = self.mpc.robot.kinematics(np.asarray(q, dtype=float))
        first_leg = self._index == 0
        path = PathConstraint.free() if first_leg else PathConstraint.plane(target, np.array([0.0, 0.0, 1.0]))
        request = MotionRequest(target_m=target, path=path, tip_speed_limit_m_s=s.speed_m_s)
        self._count += 1
        if self._phase is _Phase.MOVE:
            if float(np.linalg.norm(kin.tip_m - target)) < s.reach_tolerance_m:
                self._phase, self._count = _Phase.SETTLE, 0
            elif self._count > s.max_steps_per_point:
                return self._fail(f"point {self._index} {target.tolist()} m not reached in {s.max_steps_per_point} "
                                  f"steps (tip at {kin.tip_m.tolist()} m)")
        elif self._phase is _Phase.SETTLE and self._count >= s.settle_steps:
            self._phase, self._count, self._samples, self._xy = _Phase.MEASURE, 0, [], []
        elif self._phase is _Phase.MEASURE and image_bgr is not None:
            prior = TipPrior(tuple(self.prior.project(kin.tip_m)), self.prior.direction(kin.tip_axis))
            estimate = self.tracker.update(image_bgr, prior)
            if estimate.uv_px is not None and estimate.confidence >= s.min_confidence:
                self._samples.append(estimate.uv_px)
                self._xy.append(kin.tip_m[:2].copy())
            if len(self._samples) >= s.frames_per_point or self._count > 4 * s.frames_per_point * 2:
                self._record(target)
                if self.finished:
                    return zero
        result = self.mpc.solve(np.asarray(q, dtype=float), request, np.asarray(dq_now, dtype=float))
        if self._phase is not _Phase.MOVE:
            return zero if not result.ok else result.dq
        return result.dq

    def _record(self, target: Array) -> None:
        if self._samples:
            self.progress.uv_px.append(tuple(np.mean(np.asarray(self._samples), axis=0)))
            self.progress.xy_m.append(tuple(np.mean(np.asarray(self._xy), axis=0)))
        else:
            self.progress.skipped.append(f"point {self._index} {target.tolist()} m: tip not visible")
        self._index += 1
        self._phase, self._count = _Phase.MOVE, 0
        if self._index >= len(self.targets):
            self._finish()

    def _finish(self) -> None:
        n = len(self.progress.xy_m)
        if n < 3:
            self._fail(f"only {n} of {len(self.targets)} grid points gave a tip ({'; '.join(self.progress.skipped)})")
            return
        self.result = CameraRobotCalibration.fit(np.asarray(self.progress.xy_m), np.asarray(self.progress.uv_px),
                                                 *self.camera, working_height_m=self.settings.working_height_m)
        self._phase = _Phase.DONE
        self.progress.message = (f"{n} points, residual {self.result.residual_px:.3f} px RMS, "
                                 f"max {self.result.max_residual_px:.3f} px")

    def _fail(self, message: str) -> Array:
        self._phase = _Phase.FAILED
        self.progress.message = message
        return np.zeros(self.mpc.robot.nq)
