"""One embedded simulator and one executive session kept across many trials (soak, in-process benches).

Opening and closing a Zenoh session after it carried camera frames leaves ~16 MiB of native memory behind
(measured with eclipse-zenoh 1.10.2: 150 frames of 0.9 MB per session pair, linear over sessions; one
session carrying the same traffic stays flat). So a process that runs trial after trial keeps one
simulator and one session, and resets the simulator to a new eye per trial over `sim_control`.
"""

from __future__ import annotations

import contextlib
import subprocess
from collections.abc import Sequence

from rvc_bt.devices.embedded_sim import free_loopback_endpoint, start_simulator, stop_simulator
from rvc_bt.errors import DeviceError
from rvc_bt.executive.device_link import DeviceLink
from rvc_bt.transport.bus import query
from rvc_bt.transport.codec import JsonMessage
from rvc_bt.transport.session import TransportConfig


class SharedSimulator:
    """The simulator child process and the DeviceLink to it; `reset(seed)` before each trial; close at the end."""

    def __init__(self, sim_args: Sequence[str] = (), ns: str = "rvc") -> None:
        self.endpoint = free_loopback_endpoint()
        self._proc: subprocess.Popen[str] | None = start_simulator(
            ["--seed", "0", "--listen", self.endpoint, "--ns", ns, *sim_args])
        try:
            self.link = DeviceLink(TransportConfig(connect=(self.endpoint,), ns=ns))
        except BaseException:
            self.close()
            raise

    def reset(self, seed: int, timeout_s: float = 30.0) -> None:
        """A new eye for `seed`, the robot at home, step 0 (blocks until state 0 and frame 0 arrived)."""
        self.link.states.clear()
        self.link.frames.clear()
        query(self.link.session, self.link.keys.sim_control, JsonMessage, timeout_s,
              request=JsonMessage(kind="sim_control", data={"op": "reset", "seed": int(seed)}))
        if self.link.states.wait_for(lambda s: s.seq == 0, timeout_s) is None:
            raise DeviceError(f"simulator: no state seq 0 within {timeout_s} s after reset to seed {seed}")
        if self.link.frames.wait_for(lambda f: f.seq == 0, timeout_s) is None:
            raise DeviceError(f"simulator: no frame 0 within {timeout_s} s after reset to seed {seed}")

    def close(self) -> None:
        link = getattr(self, "link", None)
        if link is not None:
            with contextlib.suppress(Exception):
                link.close()
        if self._proc is not None:
            stop_simulator(self._proc)
            self._proc = None
