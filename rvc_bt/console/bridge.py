"""The console's one Zenoh session: subscribes to frames, tree snapshots, robot state and e-stops into a
`ConsoleState`, and publishes what the operator asks for — a goal on `ui_goal`, an e-stop or its reset.

Abort is documented as an e-stop (source "console:abort"): the robot latches it, RobotOK fails, the
running skill is halted with zero velocity and the tree fails; the reset is explicit, as for any e-stop.
"""

from __future__ import annotations

import math
import time

from rvc_bt.console.state import ConsoleState
from rvc_bt.errors import UsageError
from rvc_bt.log import get_logger
from rvc_bt.transport.bus import TypedPublisher, TypedSubscriber
from rvc_bt.transport.codec import EStop, Frame, Goal, JsonMessage, RobotState
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, open_session

_log = get_logger("console.bridge")

GOAL_SOURCE = "console"
ESTOP_SOURCE = "console"
ABORT_SOURCE = "console:abort"


class ConsoleBridge:
    """Attach a `ConsoleState` to the trial on the network described by `config`; close() when done."""

    def __init__(self, config: TransportConfig, state: ConsoleState) -> None:
        self.keys = Keys(config.ns)
        self.state = state
        self.session = open_session(config)
        try:
            self._subs: list[TypedSubscriber] = [
                TypedSubscriber(self.session, self.keys.frame, Frame, state.on_frame),
                TypedSubscriber(self.session, self.keys.bt_snapshot, JsonMessage, self._on_json),
                TypedSubscriber(self.session, self.keys.robot_state, RobotState, state.on_robot_state),
                TypedSubscriber(self.session, self.keys.estop, EStop, state.on_estop),
            ]
            # Never dropped: Zenoh may drop a default-congestion put that finds no free batch in the transmit
            # queue (a loaded machine); an E-STOP or Abort press, or a clicked goal, must not be lost.
            self._goals = TypedPublisher(self.session, self.keys.ui_goal, express=True, reliable_delivery=True)
            self._estops = TypedPublisher(self.session, self.keys.estop, express=True, reliable_delivery=True)
        except Exception:
            self.session.close()
            raise

    def _on_json(self, message: JsonMessage) -> None:
        if message.kind == "snapshot":
            self.state.on_snapshot(message.data)

    def publish_goal(self, u_px: float, v_px: float) -> Goal:
        """Publish a goal pixel of the original frame; UsageError when it is not finite, off the image, or
        sent before any frame (the image's size is not known yet)."""
        if not (math.isfinite(u_px) and math.isfinite(v_px)):
            raise UsageError(f"goal ({u_px}, {v_px}) px: expected finite pixel coordinates")
        info = self.state.frame_info()
        if info is None:  # nothing to aim at yet, and no image size to check the goal against
            raise UsageError(f"goal ({u_px:g}, {v_px:g}) px: no frame has arrived yet; pick the goal on the image")
        if not (0 <= u_px <= info.width - 1 and 0 <= v_px <= info.height - 1):
            raise UsageError(f"goal ({u_px:g}, {v_px:g}) px: off the {info.width}x{info.height} image")
        goal = Goal(u_px=float(u_px), v_px=float(v_px), source=GOAL_SOURCE, stamp_s=time.time())
        self._goals.put(goal)
        self.state.on_goal_sent(goal.u_px, goal.v_px, goal.stamp_s)
        _log.info("goal_published", key=self.keys.ui_goal, goal_px=[goal.u_px, goal.v_px],
                  subscribers=self._goals.has_subscribers())
        return goal

    def publish_estop(self, engaged: bool, source: str = ESTOP_SOURCE) -> EStop:
        """Engage (latched) or explicitly reset the e-stop on `rvc/estop`."""
        estop = EStop(engaged=engaged, source=source, stamp_s=time.time())
        self._estops.put(estop)
        self.state.on_estop(estop)  # shown at once, whether or not Zenoh loops it back
        _log.warning("estop_published", key=self.keys.estop, engaged=engaged, source=source)
        return estop

    def goal_listeners(self) -> bool:
        """Whether anything (an executive) subscribes to the goal key right now."""
        return self._goals.has_subscribers()

    def close(self) -> None:
        """Undeclare everything and close the session; safe to call twice."""
        for sub in self._subs:
            sub.close()
        self._goals.close()
        self._estops.close()
        self.session.close()
