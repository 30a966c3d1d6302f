"""An embedded simulator never outlives the process that started it (a killed executive, bench or eval)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from zenoh_util import wait_until

PARENT = """
import sys, time
from rvc_bt.devices.embedded_sim import free_loopback_endpoint, start_simulator
proc = start_simulator(["--seed", "3", "--no-render", "--listen", free_loopback_endpoint()])
print(proc.pid, flush=True)
time.sleep(120)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not yet reaped by init) counts as gone
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except OSError:
        return False


def test_a_simulator_whose_parent_is_killed_stops_by_itself() -> None:
    parent = subprocess.Popen([sys.executable, "-c", PARENT], stdout=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None
        sim_pid = int(parent.stdout.readline())
        assert _alive(sim_pid)
        parent.send_signal(signal.SIGKILL)  # no chance to stop its child
        parent.wait(10)
        assert wait_until(lambda: not _alive(sim_pid), 10.0), f"simulator {sim_pid} outlived its parent"
    finally:
        if parent.poll() is None:
            parent.kill()
        with_pid = locals().get("sim_pid")
        if isinstance(with_pid, int) and _alive(with_pid):
            os.kill(with_pid, signal.SIGKILL)
            time.sleep(0.1)
