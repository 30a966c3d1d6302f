"""`rvc-bt estop [--reset]`: latch (or explicitly release) the robot's emergency stop from any process.

The robot device latches the stop (zero velocity, mode "estopped") until a reset; the command waits until a
robot state confirms the new mode, so a script knows the stop took effect.
"""

from __future__ import annotations

import argparse
import math
import socket
import sys
import time

from rvc_bt.errors import DeviceError, UsageError
from rvc_bt.transport.bus import TypedPublisher, TypedSubscriber
from rvc_bt.transport.codec import EStop, RobotState
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, add_transport_arguments, open_session

NAME = "estop"
HELP = "engage the robot's e-stop (latched), or release it with --reset"
CONNECT_WAIT_S = 2.0  # the longest wait for the session to reach the robot before the first send


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--reset", action="store_true", help="release a latched e-stop")
    parser.add_argument("--timeout", type=float, default=3.0,
                        help="seconds to wait for the robot to confirm (above 0; the stop is sent at once either way)")
    add_transport_arguments(parser)


def run(args: argparse.Namespace) -> int:
    if not (math.isfinite(args.timeout) and args.timeout > 0.0):
        raise UsageError(f"estop --timeout {args.timeout!r}: expected a number of seconds above 0 "
                         "(how long to wait for a robot state to confirm the stop)")
    config = TransportConfig.from_args(args)
    keys = Keys(config.ns)
    session = open_session(config)
    engaged = not args.reset
    states = TypedSubscriber(session, keys.robot_state, RobotState)
    # Never dropped in a full transmit queue (Zenoh's default drops a put after ~1 ms there).
    publisher = TypedPublisher(session, keys.estop, express=True, reliable_delivery=True)
    try:
        source = f"rvc-bt estop@{socket.gethostname()}"
        # A put before Zenoh has met the robot goes nowhere: wait (at least CONNECT_WAIT_S) for its e-stop
        # subscriber first, so even a short --timeout sends a stop the robot receives.
        started = time.monotonic()
        reached = publisher.wait_for_subscribers(max(args.timeout, CONNECT_WAIT_S))
        deadline = max(started + args.timeout, time.monotonic())  # the timeout counts from the start
        confirmed = None
        while confirmed is None:  # sent at least once, then again every 0.2 s until confirmed or timed out
            publisher.put(EStop(engaged=engaged, source=source, stamp_s=time.time()))
            left = deadline - time.monotonic()
            confirmed = states.wait_for(lambda s: (s.mode == "estopped") == engaged, max(min(left, 0.2), 0.0))
            if left <= 0.2:
                break
        if confirmed is None:
            seen = "" if reached else "; no e-stop subscriber was seen, is the robot on this network?"
            raise DeviceError(f"e-stop {'engage' if engaged else 'reset'} sent on {keys.estop!r}, but no robot "
                              f"state confirmed it within {time.monotonic() - started:.1f} s{seen}")
        sys.stdout.write(f"robot {'e-stopped (latched; release with rvc-bt estop --reset)' if engaged else 'released'}"
                         f" (state seq {confirmed.seq}, mode {confirmed.mode})\n")
        return 0
    finally:
        states.close()
        publisher.close()
        session.close()
