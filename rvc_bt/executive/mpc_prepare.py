"""The executive's `on_state` hook: the MPC's state-dependent half is built before the frame is awaited.

In lockstep the device publishes a step's state before its frame, so the kinematics, Jacobian rows and
Hessian of the next solve (`RcmMpc.prepare`) are built while the frame is still on the wire, and a frame
tick only adds the target's terms after perception (the preparation/feedback split of real-time MPC).
The result of the solve is bit for bit the same either way.
"""

from __future__ import annotations

from rvc_bt.control.mpc import RcmMpc
from rvc_bt.executive.robot_link import RobotLink
from rvc_bt.transport.codec import RobotState


class PrepareMpc:
    """Prepares the MPC for each new state, but only while the tree drives it: after a tick without a
    solve (holding, waiting for a goal) it waits for the next solve rather than build one nobody uses."""

    def __init__(self, mpc: RcmMpc, robot: RobotLink) -> None:
        self.mpc = mpc
        self.robot = robot
        self.prepared = 0  # states prepared for
        self._solves_seen = mpc.solves

    def __call__(self, _state: RobotState) -> None:
        solves = self.mpc.solves
        if solves != self._solves_seen:
            self._solves_seen = solves
            self.mpc.prepare(self.robot.q, self.robot.dq)
            self.prepared += 1
