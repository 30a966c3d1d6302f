"""A lockstep session with the simulator for evaluations: one process, reset per seed, MPC-driven moves.

`SimHarness` starts `python -m sim` on a free loopback port (or connects to an endpoint), learns the robot
description and camera info through their queryables, builds the robot model and MPC, and steps in
lockstep through `SimClient`, handing back each step's state, the new frame (if one came) and the truth
record of that step. `reset(seed)` swaps in a new eye without restarting the process.
"""

from __future__ import annotations

import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rvc_bt.bench.sim_bench import SimClient, free_loopback_endpoint, start_simulator, stop_simulator
from rvc_bt.control.mpc import MpcSettings, RcmMpc
from rvc_bt.errors import DeviceError
from rvc_bt.model.description import RobotDescription
from rvc_bt.model.robot_model import RobotModel
from rvc_bt.transport.bus import query
from rvc_bt.transport.codec import CameraInfo, Frame, RobotState

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Step:
    """What one lockstep step returned: the new state, the frame published in it (or None), its truth."""

    state: RobotState
    frame: Frame | None
    truth: dict[str, Any]

    @property
    def q(self) -> Array:
        return np.asarray(self.state.q, dtype=np.float64)

    @property
    def dq(self) -> Array:
        return np.asarray(self.state.dq, dtype=np.float64)


class SimHarness:
    """Owns a simulator process (unless `connect` is given) and a lockstep client; use as a context manager."""

    def __init__(self, seed: int, connect: Sequence[str] = (), mpc_settings: MpcSettings | None = None,
                 timeout_s: float = 20.0) -> None:
        self._proc: subprocess.Popen[str] | None = None
        self.timeout_s = timeout_s
        endpoints = list(connect)
        if not endpoints:
            endpoint = free_loopback_endpoint()
            self._proc = start_simulator(["--seed", str(seed), "--listen", endpoint])
            endpoints = [endpoint]
        client: SimClient | None = None
        try:
            self.client = client = SimClient(endpoints, digest_frames=False)
            self.client.wait_ready(timeout_s)
            self.description = query(self.client.session, self.client.keys.robot_description, RobotDescription,
                                     timeout_s)
            self.camera = query(self.client.session, self.client.keys.camera_info, CameraInfo, timeout_s)
        except BaseException:
            if client is not None:  # its session's threads would keep the process from ever exiting
                client.close()
            self._stop_process()
            raise
        self.robot = RobotModel(self.description)
        # Like the executive: plan with the simulated robot's one step of command latency.
        self.mpc = RcmMpc(self.robot, mpc_settings or MpcSettings(latency_steps=1))
        self.last_command = np.zeros(self.robot.nq)
        self.seed = seed
        self._frame_seq = -1
        self.last: Step = self.reset(seed)

    def __enter__(self) -> SimHarness:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def reset(self, seed: int) -> Step:
        """A new eye for `seed`, robot at home, step 0; returns step 0 (with frame 0)."""
        self.client.control("reset", timeout_s=self.timeout_s, seed=int(seed))
        state = self.client.states.wait_for(lambda s: s.seq == 0, self.timeout_s)
        if state is None:
            raise DeviceError(f"simulator: no state seq 0 within {self.timeout_s} s after reset to seed {seed}")
        frame = self.client.frame_sub.wait_for(lambda f: f.seq == 0, self.timeout_s)
        with self.client._lock:
            self.client.truths.clear()
        self.mpc.reset()
        self.last_command = np.zeros(self.robot.nq)
        self.seed = int(seed)
        self._frame_seq = 0
        self.last = Step(state, frame, {})
        return self.last

    def scene(self, n_goals: int) -> dict[str, Any]:
        """The simulator's scene info: veins and `goal_candidates_px` (evaluation only)."""
        return self.client.control("scene", timeout_s=self.timeout_s, n=int(n_goals))

    def current_state(self) -> RobotState:
        state = self.client.states.latest()
        if state is None:
            raise DeviceError("simulator: no robot state yet")
        return state

    def step(self, dq: Array) -> Step:
        """Command `dq` for the current step and wait for the next state (blocks one lockstep round trip)."""
        state = self.client.step([float(v) for v in dq], timeout_s=self.timeout_s)
        self.last_command = np.asarray(dq, dtype=np.float64).copy()
        frame = self.client.frame_for(state, self.timeout_s)  # when one belongs to this step, that one
        if frame is None and self.client.last_frame is not None:
            raise DeviceError(f"simulator: no frame stamped {state.stamp_s:.4f} s within {self.timeout_s} s")
        new_frame = frame if frame is not None and frame.seq != self._frame_seq else None
        if new_frame is not None:
            self._frame_seq = new_frame.seq
        with self.client._lock:
            truth = self.client.truths[-1] if self.client.truths else {}
        if truth.get("step") != state.seq:
            raise DeviceError(f"simulator: truth for step {state.seq} missing (latest {truth.get('step')})")
        self.last = Step(state, new_frame, truth)
        return self.last

    def _stop_process(self) -> None:
        if self._proc is not None:
            stop_simulator(self._proc)
            self._proc = None

    def close(self) -> None:
        """Close the client and stop the simulator this harness started; safe to call twice."""
        client = getattr(self, "client", None)
        if client is not None:
            try:
                client.close()
            finally:
                self.client = None  # type: ignore[assignment]
        self._stop_process()
