"""`rvc-bt estop` from another process latches the simulated robot's stop; `--reset` releases it."""

from __future__ import annotations

import subprocess
import sys

from zenoh_util import free_port

from rvc_bt.devices.embedded_sim import start_simulator, stop_simulator


def _estop(endpoint: str, *extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "rvc_bt.cli", "--log-format", "json", "estop", "--connect",
                           endpoint, *extra], capture_output=True, text=True, timeout=60)


def test_estop_latches_and_resets_over_the_network() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sim = start_simulator(["--seed", "1", "--listen", endpoint, "--no-render"])
    try:
        engaged = _estop(endpoint)
        assert engaged.returncode == 0, engaged.stderr
        assert "e-stopped" in engaged.stdout and "mode estopped" in engaged.stdout
        released = _estop(endpoint, "--reset")
        assert released.returncode == 0, released.stderr
        assert "released" in released.stdout
    finally:
        stop_simulator(sim)


def test_estop_without_a_robot_says_so() -> None:
    proc = _estop(f"tcp/127.0.0.1:{free_port()}", "--timeout", "0.5")
    assert proc.returncode == 1
    assert "no robot state confirmed it within 0.5 s" in proc.stderr
