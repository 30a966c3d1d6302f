"""A command lost on the way to a lockstep device is sent again, so the trial does not stall.

In lockstep the device moves only when the command for its current step arrives; it republishes the
same state while it waits. A command dropped by a congested link (seen in CI: a relay flooded with
garbage) used to leave both sides waiting until the executive's state timeout declared the robot lost.
Real simulator process and real Zenoh; the only fake is our own publisher wrapper that loses puts.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from zenoh_util import loopback_endpoint

from rvc_bt.devices.embedded_sim import start_simulator, stop_simulator
from rvc_bt.errors import DeviceError
from rvc_bt.executive.device_link import DeviceLink
from rvc_bt.executive.robot_link import RobotLink
from rvc_bt.transport.codec import RobotState
from rvc_bt.transport.session import TransportConfig

DOWN = np.array([0.0, 0.0, -1e-3, 0.0, 0.0])


class LossyPublisher:
    """Our publisher interface, losing the next `drop` puts (a congested link) and passing the rest."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.drop = 0
        self.dropped = 0

    def put(self, message: Any) -> None:
        if self.drop > 0:
            self.drop -= 1
            self.dropped += 1
            return
        self.inner.put(message)


@pytest.fixture
def link() -> Iterator[DeviceLink]:
    endpoint = loopback_endpoint()
    proc = start_simulator(["--listen", endpoint, "--seed", "3", "--no-render"])
    device = DeviceLink(TransportConfig(connect=(endpoint,)))
    try:
        yield device
    finally:
        device.close()
        stop_simulator(proc)


def step(link: DeviceLink, robot: RobotLink, after_seq: int, **wait: Any) -> int:
    state = link.wait_state(after_seq, **wait)
    robot.begin_tick(state)
    robot.command(DOWN)
    robot.flush()
    return state.seq


def test_a_lost_command_is_resent_and_the_device_steps(link: DeviceLink) -> None:
    lossy = LossyPublisher(link.commands)
    robot = RobotLink(lossy, 5)  # type: ignore[arg-type]
    seq = step(link, robot, -1, timeout_s=20.0)
    lossy.drop = 2  # this step's command and its first resend are lost
    seq = step(link, robot, seq, timeout_s=5.0, resend=robot.resend)
    state = link.wait_state(seq, 3.0, resend=robot.resend, resend_after_s=0.25)
    assert state.seq == seq + 1 and lossy.dropped == 2
    assert robot.log.resent >= 2


def test_without_resending_a_lost_command_stalls_the_device(link: DeviceLink) -> None:
    lossy = LossyPublisher(link.commands)
    robot = RobotLink(lossy, 5)  # type: ignore[arg-type]
    seq = step(link, robot, -1, timeout_s=20.0)
    lossy.drop = 1
    seq = step(link, robot, seq, timeout_s=5.0)
    with pytest.raises(DeviceError, match="no state newer"):
        link.wait_state(seq, 1.0)


def test_resend_repeats_the_last_command_unchanged() -> None:
    sent: list[Any] = []

    class Recorder:
        def put(self, message: Any) -> None:
            sent.append(message)

    robot = RobotLink(Recorder(), 5)  # type: ignore[arg-type]
    assert robot.resend() is None and sent == []  # nothing sent yet: nothing to repeat
    robot.begin_tick(RobotState(seq=7, stamp_s=0.1, q=(0.0,) * 5, dq=(0.0,) * 5, mode="ok"))
    robot.command(DOWN)
    first = robot.flush()
    again = robot.resend()
    assert again == first and sent == [first, first] and robot.log.sent == 1 and robot.log.resent == 1
