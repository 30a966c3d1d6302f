"""Start and stop the simulator as a child process on loopback (`python -m sim`), as `rvc-bt run` does.

The executive talks to it only over Zenoh, exactly as to real devices; nothing here imports `sim`.
"""

from __future__ import annotations

import socket
import subprocess
import sys
import time
from collections.abc import Sequence

from rvc_bt.errors import DeviceError


def free_loopback_endpoint() -> str:
    """A Zenoh endpoint on a TCP port of 127.0.0.1 that is free right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def start_simulator(args: Sequence[str], ready_timeout_s: float = 60.0) -> subprocess.Popen[str]:
    """Start `python -m sim ARGS` and wait for its ready line (blocks); the caller stops it."""
    # Its own session: a Ctrl-C in the terminal goes to the executive only, which stops the robot, runs the
    # abort policy (it needs the device) and then stops the simulator; --exit-with-parent covers a crash.
    proc = subprocess.Popen([sys.executable, "-m", "sim", "--exit-with-parent", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL, text=True, start_new_session=True)
    assert proc.stdout is not None
    deadline = time.monotonic() + ready_timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if "rvc-bt sim ready" in line:
            return proc
        if not line and proc.poll() is not None:
            break
    proc.kill()
    proc.wait()
    raise DeviceError(f"simulator {list(args)!r} did not become ready within {ready_timeout_s} s "
                      f"(exit code {proc.poll()})")


def stop_simulator(proc: subprocess.Popen[str], timeout_s: float = 10.0) -> int:
    """SIGTERM the simulator and wait (kill after `timeout_s`); returns its exit code."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    if proc.stdout is not None:
        proc.stdout.close()
    return int(proc.returncode)
