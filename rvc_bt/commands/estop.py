"""`rvc-bt estop [--reset]`: latch (or explicitly release) the robot's emergency stop from any process.

The robot device latches the stop (zero velocity, mode "estopped") until a reset; the command waits until a
robot state confirms the new mode, so a script knows the stop took effect.
"""

from __future__ import annotations

import argparse
import socket
import sys
import time

from rvc_bt.errors import DeviceError
from rvc_bt.transport.bus import TypedPublisher, TypedSubscriber
from rvc_bt.transport.codec import EStop, RobotState
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, add_transport_arguments, open_session

NAME = "estop"
HELP = "engage the robot's e-stop (latched), or release it with --reset"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--reset", action="store_true", help="release a latched e-stop")
    parser.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for the robot to confirm")
    add_transport_arguments(parser)


def run(args: argparse.Namespace) -> int:
    config = TransportConfig.from_args(args)
    keys = Keys(config.ns)
    session = open_session(config)
    engaged = not args.reset
    states = TypedSubscriber(session, keys.robot_state, RobotState)
    publisher = TypedPublisher(session, keys.estop, express=True)
    try:
        source = f"rvc-bt estop@{socket.gethostname()}"
        deadline = time.monotonic() + args.timeout
        confirmed = None
        while time.monotonic() < deadline and confirmed is None:
            publisher.put(EStop(engaged=engaged, source=source, stamp_s=time.time()))
            confirmed = states.wait_for(lambda s: (s.mode == "estopped") == engaged, 0.2)
        if confirmed is None:
            raise DeviceError(f"e-stop {'engage' if engaged else 'reset'} sent on {keys.estop!r}, but no robot "
                              f"state confirmed it within {args.timeout:.1f} s (is the robot on this network?)")
        sys.stdout.write(f"robot {'e-stopped (latched; release with rvc-bt estop --reset)' if engaged else 'released'}"
                         f" (state seq {confirmed.seq}, mode {confirmed.mode})\n")
        return 0
    finally:
        states.close()
        publisher.close()
        session.close()
