"""Camera–robot calibration: the affine fit, the file contract (refusing stale files), and the routine over
the real simulator process (Zenoh, lockstep)."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
import structlog

from rvc_bt.cli import main
from rvc_bt.commands.calibrate import calibrate_over
from rvc_bt.devices.embedded_sim import free_loopback_endpoint, start_simulator, stop_simulator
from rvc_bt.errors import UsageError
from rvc_bt.executive.device_link import DeviceLink
from rvc_bt.model.robot_model import RobotModel
from rvc_bt.perception.calibration import CameraRobotCalibration
from rvc_bt.perception.calibration_routine import CalibrationSettings
from rvc_bt.transport.session import TransportConfig
from sim.camera_model import CameraModel

TRUE = np.array([[136.0e3, 800.0, 321.0], [-500.0, -136.6e3, 238.0]])


def _points(n: int = 9) -> np.ndarray:
    g = np.linspace(-0.8e-3, 0.8e-3, 3)
    return np.array([(x, y) for x in g for y in g])[:n]


def test_fit_recovers_an_affine_map_and_reports_the_residual() -> None:
    xy = _points()
    rng = np.random.default_rng(0)
    uv = xy @ TRUE[:, :2].T + TRUE[:, 2] + rng.normal(0, 0.2, (len(xy), 2))
    cal = CameraRobotCalibration.fit(xy, uv, 640, 480, 136.33)
    assert np.allclose(cal.project(xy), uv, atol=0.6)
    assert 0.05 < cal.residual_px < 0.4
    assert cal.max_residual_px >= cal.residual_px
    assert np.allclose(cal.unproject(cal.project(xy)), xy, atol=1e-12)
    assert cal.points == 9


def test_prior_is_the_camera_info_map() -> None:
    prior = CameraRobotCalibration.prior(640, 480, 136.33)
    pts = np.array([[0.0, 0.0], [1e-3, -0.5e-3], [-1.2e-3, 0.9e-3]])
    assert np.allclose(prior.project(pts), CameraModel().project(pts), atol=1e-9)
    assert prior.direction(np.array([1.0, 1.0, -5.0])) == pytest.approx((2 ** -0.5, -(2 ** -0.5)))


@pytest.mark.parametrize(("xy", "words"), [
    (np.array([[0.0, 0.0], [1e-3, 0.0]]), ">= 3"),
    (np.array([[0.0, 0.0], [1e-3, 0.0], [2e-3, 0.0], [3e-3, 0.0]]), "collinear"),
    (np.array([[0.0, 0.0], [1e-3, 0.0], [np.nan, 1e-3]]), "NaN"),
], ids=["too-few", "collinear", "nan"])
def test_fit_refuses_bad_points(xy: np.ndarray, words: str) -> None:
    with pytest.raises(UsageError) as e:
        CameraRobotCalibration.fit(xy, np.zeros_like(xy), 640, 480, 136.33)
    assert words in str(e.value)


def test_save_load_round_trip(tmp_path: Path) -> None:
    xy = _points()
    cal = CameraRobotCalibration.fit(xy, xy @ TRUE[:, :2].T + TRUE[:, 2], 640, 480, 136.33, working_height_m=3e-4)
    path = tmp_path / "sub" / "cal.json"
    cal.save(path)
    back = CameraRobotCalibration.load(path, 640, 480, 136.33)
    assert np.allclose(back.a, cal.a)
    assert (back.width_px, back.height_px, back.px_per_mm, back.points) == (640, 480, 136.33, 9)
    assert back.working_height_m == pytest.approx(3e-4)


@pytest.mark.parametrize(("camera", "words"), [
    ((800, 600, 136.33), ("640x480", "800x600")),
    ((640, 480, 120.0), ("136.33", "120.0")),
], ids=["other-size", "other-scale"])
def test_load_refuses_a_mismatched_file_naming_file_and_both_values(
        tmp_path: Path, camera: tuple[int, int, float], words: tuple[str, str]) -> None:
    path = tmp_path / "cal.json"
    CameraRobotCalibration.prior(640, 480, 136.33).save(path)
    with pytest.raises(UsageError) as e:
        CameraRobotCalibration.load(path, *camera)
    assert str(path) in str(e.value)
    assert all(w in str(e.value) for w in words)


@pytest.mark.parametrize(("text", "words"), [
    ("not json", "not a readable JSON"),
    (json.dumps({"format": "something-else", "version": 1}), "expected format"),
    (json.dumps({"format": "rvc-bt/camera-robot-calibration", "version": 1, "matrix": [[1, 2]],
                 "camera": {"width_px": 640, "height_px": 480, "px_per_mm": 136.33}}), "malformed"),
    (json.dumps({"format": "rvc-bt/camera-robot-calibration", "version": 1, "matrix": [[1, 0, 0], [2, 0, 0]],
                 "camera": {"width_px": 640, "height_px": 480, "px_per_mm": 136.33}}), "invertible"),
], ids=["garbage", "format", "short-matrix", "singular"])
def test_load_refuses_files_that_are_not_calibrations(tmp_path: Path, text: str, words: str) -> None:
    path = tmp_path / "cal.json"
    path.write_text(text)
    with pytest.raises(UsageError) as e:
        CameraRobotCalibration.load(path)
    assert words in str(e.value) and str(path) in str(e.value)


def test_missing_file_says_how_to_make_one(tmp_path: Path) -> None:
    with pytest.raises(UsageError) as e:
        CameraRobotCalibration.load(tmp_path / "none.json")
    assert "rvc-bt calibrate" in str(e.value)


def test_routine_over_the_simulator_fits_the_true_camera() -> None:
    # Seed 21's grid once made the warm-started QP report "infeasible" at five corners (zero velocity
    # for a tick each); a cold re-solve of the same QP is feasible, so no tick may stop the robot now.
    # The routine talks to the device as the executive does (DeviceLink: no truth key), as on a real robot.
    endpoint = free_loopback_endpoint()
    proc = start_simulator(["--seed", "21", "--listen", endpoint])
    link = None
    try:
        link = DeviceLink(TransportConfig(connect=(endpoint,)))
        info = link.fetch_info()
        with structlog.testing.capture_logs() as logs:
            routine = calibrate_over(link, RobotModel(info.description), info.camera, CalibrationSettings())
    finally:
        if link is not None:
            link.close()
        stop_simulator(proc)
    assert not routine.failed, routine.progress.message
    assert [e for e in logs if e["event"] == "mpc_zero_velocity"] == []
    cal = routine.result
    assert cal is not None and cal.points == 9
    assert cal.residual_px <= 0.5
    grid = np.array([(x, y) for x in np.linspace(-1.5e-3, 1.5e-3, 5) for y in np.linspace(-1e-3, 1e-3, 5)])
    assert float(np.abs(cal.project(grid) - CameraModel().project(grid)).max()) <= 1.0


@pytest.mark.parametrize(("flags", "words"), [
    (["--working-height-mm", "-0.4"], "--working-height-mm -0.4"),  # inside the retina: the skill refuses it too
    (["--working-height-mm", "nan"], "--working-height-mm nan"),
    (["--extent-mm", "5"], "--extent-mm 5.0"),
    (["--grid", "40"], "--grid 40"),
    (["--max-residual-px", "0"], "--max-residual-px 0.0"),
])
def test_cli_refuses_settings_outside_the_calibrate_skill_s_bounds_before_starting(
        flags: list[str], words: str, capsys: pytest.CaptureFixture[str]) -> None:
    started = time.monotonic()
    assert main(["calibrate", *flags]) == 2
    err = capsys.readouterr().err
    assert words in err, err
    assert time.monotonic() - started < 1.5  # refused before a simulator could start (it takes seconds)
