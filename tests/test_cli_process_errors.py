"""Bad input at the process level is exit 2 with the flag named, never a traceback: a negative simulator
seed, a listen port another process holds, a binary file given as a calibration, output piped into a
reader that leaves early (each found by a review in session 17)."""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

from drivers.camera_opencv import load_px_per_mm
from rvc_bt.errors import UsageError
from rvc_bt.perception.calibration import CameraRobotCalibration

ROOT = Path(__file__).resolve().parents[1]
BINARY = b"\x89MCAP0\r\n" + bytes(range(256))


def _python(*args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout_s)


def test_the_simulator_refuses_a_negative_seed() -> None:
    for argv in (("-m", "rvc_bt.cli", "sim", "--seed", "-1"), ("-m", "sim", "--seed", "-1")):
        proc = _python(*argv)
        assert proc.returncode == 2, proc.stderr[-1500:]
        assert "--seed -1: expected an integer >= 0" in proc.stderr and "Traceback" not in proc.stderr


def test_a_listen_port_in_use_is_bad_input_naming_it() -> None:
    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        endpoint = f"tcp/127.0.0.1:{held.getsockname()[1]}"
        proc = _python("-m", "sim", "--listen", endpoint)
    assert proc.returncode == 2, proc.stderr[-1500:]
    assert f"--listen {endpoint}: address already in use" in proc.stderr


@pytest.mark.parametrize("load", [
    lambda path: CameraRobotCalibration.load(path, 640, 480, 136.33),
    lambda path: load_px_per_mm(None, path),
], ids=["camera-robot calibration", "driver px/mm calibration"])
def test_a_binary_calibration_file_is_refused_by_name(tmp_path: Path, load: object) -> None:
    path = tmp_path / "rec.mcap"
    path.write_bytes(BINARY)
    with pytest.raises(UsageError, match=r"not (a )?readable JSON") as err:
        load(path)  # type: ignore[operator]
    assert str(path) in str(err.value)


def test_output_into_a_reader_that_leaves_early_ends_quietly() -> None:
    cli = subprocess.Popen([sys.executable, "-m", "rvc_bt.cli", "show", "trees/cannulation.yaml", "--table"],
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert cli.stdout is not None and cli.stderr is not None
    cli.stdout.readline()
    cli.stdout.close()  # `| head -1`
    err = cli.stderr.read()
    cli.wait(timeout=60)
    assert "Traceback" not in err and "BrokenPipeError" not in err, err[-1500:]
