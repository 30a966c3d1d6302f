"""`rvc-bt estop` from another process latches the simulated robot's stop; `--reset` releases it."""

from __future__ import annotations

import subprocess
import sys

from zenoh_util import free_port

from rvc_bt.devices.embedded_sim import start_simulator, stop_simulator
from rvc_bt.transport.bus import TypedSubscriber
from rvc_bt.transport.codec import RobotState
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, open_session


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
    # it waited CONNECT_WAIT_S (2 s) for a robot to appear before giving up, and says so
    assert "no robot state confirmed it within 2." in proc.stderr
    assert "no e-stop subscriber was seen" in proc.stderr


def test_a_timeout_that_is_not_above_zero_is_refused_before_any_session_opens() -> None:
    for bad in ("0", "-1", "nan"):
        proc = _estop(f"tcp/127.0.0.1:{free_port()}", "--timeout", bad)
        assert proc.returncode == 2, (bad, proc.stderr)
        assert f"--timeout {float(bad)!r}" in proc.stderr and "above 0" in proc.stderr


def test_a_short_timeout_still_sends_the_stop_and_the_robot_latches_it() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    sim = start_simulator(["--seed", "1", "--listen", endpoint, "--no-render"])
    session = open_session(TransportConfig(connect=(endpoint,)))
    states = TypedSubscriber(session, Keys("rvc").robot_state, RobotState)
    try:
        assert states.wait_first(10.0) is not None and states.latest().mode != "estopped"
        _estop(endpoint, "--timeout", "0.01")  # too short to wait for a confirmation, never too short to send
        latched = states.wait_for(lambda s: s.mode == "estopped", 5.0)  # the device republishes every 0.2 s
        assert latched is not None
    finally:
        states.close()
        session.close()
        stop_simulator(sim)
