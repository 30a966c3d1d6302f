"""Everything the executive reads from and writes to the devices, over one Zenoh session.

In: robot state, camera frames, goals from the console, e-stop notices; queried once: the robot
description and the camera info. Out: robot commands, tree snapshots, e-stop. Nothing here reads the
simulator's ground truth.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from rvc_bt.errors import DeviceError
from rvc_bt.log import get_logger
from rvc_bt.model.description import RobotDescription
from rvc_bt.transport.bus import TypedPublisher, TypedSubscriber, query
from rvc_bt.transport.codec import CameraInfo, EStop, Frame, Goal, JsonMessage, RobotState
from rvc_bt.transport.frame_timing import wait_frame_stamped
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, open_session

# A lockstep device republishes its state every 0.2 s while it waits (sim.server.REPUBLISH_PERIOD_S);
# a command unanswered for longer than that is presumed lost.
RESEND_AFTER_S = 0.25
# How long a trial waits for its devices to answer (an executive may be started before them), and after
# how long it says so.
DEVICE_WAIT_S = 30.0
_QUIET_WAIT_S = 3.0
_log = get_logger("device_link")


@dataclass(frozen=True)
class DeviceInfo:
    """What the devices told us about themselves at connection time."""

    description: RobotDescription
    camera: CameraInfo


class DeviceLink:
    """The executive's one session: subscribers, publishers and the start-up queries."""

    def __init__(self, config: TransportConfig) -> None:
        self.keys = Keys(config.ns)
        self.session: zenoh.Session = open_session(config)
        self.states: TypedSubscriber[RobotState] = TypedSubscriber(self.session, self.keys.robot_state, RobotState)
        self.frames: TypedSubscriber[Frame] = TypedSubscriber(self.session, self.keys.frame, Frame)
        self.goals: TypedSubscriber[Goal] = TypedSubscriber(self.session, self.keys.ui_goal, Goal)
        self.commands = TypedPublisher(self.session, self.keys.robot_command, express=True, reliable_delivery=True)
        self.snapshots = TypedPublisher(self.session, self.keys.bt_snapshot)
        self.estops = TypedPublisher(self.session, self.keys.estop, express=True, reliable_delivery=True)

    def fetch_info(self, timeout_s: float = DEVICE_WAIT_S) -> DeviceInfo:
        """Query the robot description and camera info (blocks; DeviceError naming the silent key).

        Waits up to `timeout_s` for devices that are still starting (an executive started first, Zenoh's
        reconnect back-off reaching several seconds), and says after a few seconds what it waits for.
        """
        try:
            description = query(self.session, self.keys.robot_description, RobotDescription,
                                min(timeout_s, _QUIET_WAIT_S))
        except DeviceError:
            if timeout_s <= _QUIET_WAIT_S:
                raise
            _log.warning("waiting_for_devices", key=self.keys.robot_description, up_to_s=timeout_s,
                         hint="start the robot/simulator (`rvc-bt sim --listen EP`) and check --connect/--ns")
            description = query(self.session, self.keys.robot_description, RobotDescription,
                                timeout_s - _QUIET_WAIT_S)
        camera = query(self.session, self.keys.camera_info, CameraInfo, min(timeout_s, 10.0))
        return DeviceInfo(description=description, camera=camera)

    def wait_state(self, after_seq: int, timeout_s: float, resend: Callable[[], object] | None = None,
                   resend_after_s: float = RESEND_AFTER_S) -> RobotState:
        """Block until a robot state newer than `after_seq` arrives (DeviceError when the robot is silent).

        With `resend` (lockstep), call it every `resend_after_s` without a newer state: a lost command
        would otherwise stall a device that waits for it.
        """
        deadline = time.monotonic() + timeout_s
        before = self.states.latest()
        state = None
        while state is None:
            left = deadline - time.monotonic()
            if left <= 0.0:
                break
            state = self.states.wait_for(lambda s: s.seq > after_seq,
                                         left if resend is None else min(left, resend_after_s))
            if state is None and resend is not None and time.monotonic() < deadline:
                resend()
        if state is None:
            raise DeviceError(f"robot: no state newer than seq {after_seq} on {self.keys.robot_state!r} "
                              f"within {timeout_s:.1f} s ({_why_silent(before, self.states.latest(), after_seq)})")
        return state

    def wait_frame(self, min_stamp_s: float, timeout_s: float) -> Frame | None:
        """Block until a frame stamped at or after `min_stamp_s` arrives; None on timeout."""
        return wait_frame_stamped(self.frames, min_stamp_s, timeout_s)

    def publish_snapshot(self, data: dict) -> None:
        self.snapshots.put(JsonMessage(kind="snapshot", data=data))

    def estop(self, engaged: bool, source: str, stamp_s: float) -> None:
        self.estops.put(EStop(engaged=engaged, source=source, stamp_s=stamp_s))

    def close(self) -> None:
        for item in (self.states, self.frames, self.goals, self.commands, self.snapshots, self.estops):
            item.close()
        self.session.close()


def _why_silent(before: RobotState | None, latest: RobotState | None, after_seq: int) -> str:
    """What the robot's last states say about why none newer came: it restarted (its seq went back), it
    refuses our commands (another sender owns it), or nothing at all (is it running?)."""
    if latest is not None and latest.seq < after_seq:
        return (f"the device restarted: its state seq went back to {latest.seq}; start the trial again")
    if latest is not None and before is not None and latest.rejected_commands > before.rejected_commands:
        return (f"the robot refused {latest.rejected_commands - before.rejected_commands} of our commands "
                "meanwhile: another sender may own it (a second executive, a calibration); wait for it to "
                "finish or release it with `rvc-bt estop` then `rvc-bt estop --reset`")
    return "is the robot device running?"
