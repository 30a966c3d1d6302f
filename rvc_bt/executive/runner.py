"""The executive loop: one tree tick per robot state, perception on each new frame, one command per tick.

Lockstep (the default with the embedded simulator) and real time run the same loop: wait for the next
robot state, process the frame that belongs to it, tick the tree once, send the tick's command, and only
then do what the command does not need (snapshot, the `on_tick` hook, garbage collection: `TickGc`). It
ends when the root succeeds or fails, on the time budget, on a silent device, or on Ctrl-C; in every case
the running skill is halted and a zero-velocity command goes out.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import py_trees

from rvc_bt.errors import DeviceError
from rvc_bt.executive import interrupt
from rvc_bt.executive.device_link import DeviceLink
from rvc_bt.executive.gc_policy import TickGc
from rvc_bt.executive.robot_link import RobotLink
from rvc_bt.executive.snapshot import SnapshotStream, describe_tree
from rvc_bt.log import get_logger
from rvc_bt.transport.codec import Frame, RobotCommand, RobotState
from rvc_bt.transport.frame_timing import frame_due

_log = get_logger("executive")


@dataclass(frozen=True)
class RunOutcome:
    """How the tree ended: status of the root, why, and how long it took (simulated and wall)."""

    status: str  # "success" | "failure" | "interrupted" | "timeout" | "device_lost"
    reason: str
    ticks: int
    duration_s: float
    wall_s: float

    @property
    def success(self) -> bool:
        return self.status == "success"


class Executive:
    """Runs one tree against the devices behind a DeviceLink."""

    def __init__(self, root: py_trees.behaviour.Behaviour, link: DeviceLink, robot: RobotLink,
                 on_frame: Callable[[Frame, RobotState], None], snapshots: SnapshotStream | None,
                 entries: Callable[[], dict], frame_rate_hz: float, lockstep: bool = True,
                 state_timeout_s: float = 5.0,
                 on_tick: Callable[[int, RobotState, RobotCommand | None, dict], None] | None = None,
                 abort_root: py_trees.behaviour.Behaviour | None = None, abort_budget_s: float = 20.0,
                 on_state: Callable[[RobotState], None] | None = None) -> None:
        self.root = root
        self.link = link
        self.robot = robot
        self.on_frame = on_frame
        self.snapshots = snapshots
        self.entries = entries
        self.frame_rate_hz = frame_rate_hz
        self.lockstep = lockstep
        self.state_timeout_s = state_timeout_s
        # Work that needs only the state (the MPC's linearization), run before the frame is awaited: in
        # lockstep the device publishes the state first, so this overlaps the frame's transfer.
        self.on_state = on_state
        self.on_tick = on_tick  # e.g. the recorder: (tick, state, command sent, entries) after every tick
        self.abort_root = abort_root
        self.abort_budget_s = abort_budget_s
        self.abort_status: str | None = None
        self._halted_nodes: list[dict[str, Any]] | None = None  # the main tree as it stood when halted
        self._abort_nodes: list[dict[str, Any]] | None = None  # the abort policy as it ended
        self.ticks = 0
        self._last_frame_seq = -1
        self.gc = TickGc()

    def _frame_for(self, state: RobotState) -> Frame | None:
        """The frame that belongs to this state: in lockstep wait for it when one is due."""
        if self.lockstep:
            if frame_due(state.stamp_s, self.frame_rate_hz):
                return self.link.wait_frame(state.stamp_s, self.state_timeout_s)
            return None
        return self.link.frames.latest()

    def run(self, max_duration_s: float) -> RunOutcome:
        """Tick until the root finishes or the budget is spent (blocks); no automatic GC meanwhile (`TickGc`)."""
        with self.gc:
            return self._run(max_duration_s)

    def _run(self, max_duration_s: float) -> RunOutcome:
        tree = py_trees.trees.BehaviourTree(self.root)
        started_wall = time.monotonic()
        start_stamp: float | None = None
        budget = _Budget(max_duration_s)
        last_seq = -1
        status, reason = "failure", ""
        state: RobotState | None = None
        try:
            while True:
                if interrupt.take():  # a signal whose KeyboardInterrupt something swallowed
                    raise KeyboardInterrupt
                state = self._tick(tree, self.root, last_seq)
                last_seq = state.seq
                if start_stamp is None:
                    start_stamp = state.stamp_s
                if self.root.status == py_trees.common.Status.SUCCESS:
                    status, reason = "success", "the tree succeeded"
                    break
                if self.root.status == py_trees.common.Status.FAILURE:
                    failed = [n for n in self.root.iterate() if n.status == py_trees.common.Status.FAILURE]
                    detail = "; ".join(f"{n.name}: {n.feedback_message}" for n in reversed(failed)
                                       if n.feedback_message)
                    status, reason = "failure", detail or "the tree failed"
                    break
                # A tree without a RobotOK guard running would go on after a reset. While a skill waits for the
                # operator (a goal click) nothing moves: the e-stop stays latched, and the wait goes on.
                waiting = _waits_for_operator(self.root)  # one walk of the tree a tick, for both checks
                if state.mode == "estopped" and not waiting:
                    status, reason = "failure", f"e-stop engaged (robot state seq {state.seq}): the trial stops here"
                    break
                if budget.spent(state.stamp_s, waiting):
                    status, reason = "timeout", budget.describe()
                    break
        except KeyboardInterrupt:
            interrupt.take()  # handled: the abort policy runs, and only a second signal stops it
            status, reason = "interrupted", "interrupted (SIGINT/SIGTERM)"
        except DeviceError as exc:
            status, reason = "device_lost", str(exc)
        except Exception as exc:  # a bug in a hook or a plug-in: fail the trial safely, never crash out of it
            _log.exception("run_error", error=repr(exc))
            status, reason = "failure", f"internal error: {type(exc).__name__}: {exc}"
        finally:
            last_seq = self._halt(last_seq, status, reason)
        final_root, final_nodes = self.root, self._halted_nodes
        if status in ("failure", "interrupted", "timeout") and self.abort_root is not None and state is not None:
            self.abort_status = self._run_abort(last_seq)
            reason += f"; abort policy: {self.abort_status}"
            final_root, final_nodes = self.abort_root, self._abort_nodes
        self._publish_final(status, reason, final_root, final_nodes)
        duration = 0.0 if state is None or start_stamp is None else state.stamp_s - start_stamp
        _log.info("run_finished", status=status, reason=reason, ticks=self.ticks, duration_s=round(duration, 3),
                  operator_wait_s=round(budget.operator_wait_s, 3))
        return RunOutcome(status, reason, self.ticks, duration, time.monotonic() - started_wall)

    def _tick(self, tree: py_trees.trees.BehaviourTree, root: py_trees.behaviour.Behaviour,
              last_seq: int) -> RobotState:
        """One control step: next state, its frame, one tree tick, one command; then snapshot, hook, GC.

        Everything after `flush` is off the frame → command path: the device already has its command.
        """
        state = self._next_state(last_seq, self.state_timeout_s)
        self.robot.begin_tick(state)
        if self.on_state is not None:
            self.on_state(state)
        frame = self._frame_for(state)
        if frame is not None and frame.seq > self._last_frame_seq:
            self._last_frame_seq = frame.seq
            self.on_frame(frame, state)
        tree.tick()
        self.ticks += 1
        command = self.robot.flush()
        entries = self.entries()
        if self.snapshots is not None:
            self.snapshots.maybe_publish(self.ticks, state.stamp_s, entries, root=root)
        if self.on_tick is not None:
            self.on_tick(self.ticks, state, command, entries)
        self.gc.after_command()
        return state

    def _next_state(self, after_seq: int, timeout_s: float) -> RobotState:
        """The device's next state; in lockstep the last command is resent while the device does not advance."""
        return self.link.wait_state(after_seq, timeout_s, resend=self.robot.resend if self.robot.lockstep else None)

    def _run_abort(self, last_seq: int) -> str:
        """Tick the abort policy (e.g. retract if safe, else hold) until it ends; a second Ctrl-C stops it."""
        assert self.abort_root is not None
        _log.warning("abort_policy_start")
        tree = py_trees.trees.BehaviourTree(self.abort_root)
        start: float | None = None
        outcome = "did not finish"
        failures: dict[str, str] = {}  # node name → why it failed, in the order seen (a selector resets them)
        try:
            while True:
                if interrupt.take():
                    raise KeyboardInterrupt
                state = self._tick(tree, self.abort_root, last_seq)
                last_seq = state.seq
                start = state.stamp_s if start is None else start
                _note_failures(self.abort_root, failures)
                if self.abort_root.status == py_trees.common.Status.SUCCESS:
                    outcome = _completed(failures)
                    break
                if self.abort_root.status == py_trees.common.Status.FAILURE:
                    outcome = f"failed ({self.abort_root.feedback_message or 'see the snapshot'})"
                    break
                if state.stamp_s - start > self.abort_budget_s:
                    outcome = f"stopped after {self.abort_budget_s:g} s"
                    break
        except KeyboardInterrupt:
            outcome = "interrupted"
        except DeviceError as exc:
            outcome = f"device lost ({exc})"
        except Exception as exc:  # as in the run: the robot still gets its zero below
            _log.exception("abort_policy_error", error=repr(exc))
            outcome = f"failed (internal error: {type(exc).__name__}: {exc})"
        finally:
            self._abort_nodes = describe_tree(self.abort_root)  # as it ended, before a stop resets it
            self._stop_tree(self.abort_root)
            self._send_zero("abort policy ended")
        _log.warning("abort_policy_end", outcome=outcome)
        return outcome

    def _halt(self, last_seq: int, status: str, reason: str) -> int:
        """Stop whatever runs (terminate → zero velocity) and send that zero (`_send_zero`); viewers get the
        tree as it stood when halted (the stop resets a running tree's statuses), and an abort policy's
        snapshots carry it as "after", with why it was halted.

        Returns the seq of the last state answered, so an abort policy continues from the next one.
        """
        self._halted_nodes = describe_tree(self.root)
        self._stop_tree(self.root)
        nxt = self._send_zero("run ended")
        if self.snapshots is not None:
            self.snapshots.after = {"status": status, "reason": reason, "nodes": self._halted_nodes}
        if nxt is None:
            return last_seq
        if self.snapshots is not None:
            self.snapshots.maybe_publish(self.ticks, nxt.stamp_s, self.entries(), force=True,
                                         nodes=self._halted_nodes)
        return nxt.seq

    def _publish_final(self, status: str, reason: str, root: py_trees.behaviour.Behaviour,
                       nodes: list[dict[str, Any]] | None) -> None:
        """The trial's last snapshot ("ended": status and reason), whatever happened to the device."""
        if self.snapshots is None:
            return
        state = self.robot.state
        try:
            self.snapshots.publish_final(self.ticks, 0.0 if state is None else state.stamp_s, self.entries(),
                                         {"status": status, "reason": reason}, root=root, nodes=nodes)
        except Exception as exc:  # a viewer's snapshot must never turn a finished trial into a crash
            _log.warning("final_snapshot_failed", error=repr(exc))

    @staticmethod
    def _stop_tree(root: py_trees.behaviour.Behaviour) -> None:
        """Terminate a running tree; a plug-in's terminate that raises is logged and must not skip the zero."""
        if root.status != py_trees.common.Status.RUNNING:
            return
        try:
            root.stop(py_trees.common.Status.INVALID)
        except Exception as exc:
            _log.exception("stop_tree_error", tree=root.name, error=repr(exc))

    def _send_zero(self, reason: str) -> RobotState | None:
        """Command zero velocity for the newest state the robot link took: that state itself when the tick
        that took it ended before its command went out, else the device's next one (a command with an
        answered seq would be refused as stale). Returns the state answered; None when there is none
        (no state yet, or the device did not answer within a second, or a further interrupt)."""
        current = self.robot.state
        if current is None:
            return None
        sent = self.robot.last_command
        try:
            if sent is not None and sent.seq >= current.seq:
                nxt = self._next_state(current.seq, min(1.0, self.state_timeout_s))
            else:
                nxt = current
        except (DeviceError, KeyboardInterrupt):
            return None
        self.robot.begin_tick(nxt)
        self.robot.stop(reason)
        self.robot.flush()
        return nxt


class _Budget:
    """The procedure's time budget on the device clock, leaving out ticks spent waiting for a person (a
    goal click): a lockstep clock runs ~10x faster than the person, so it would spend the budget on the wait."""

    def __init__(self, max_duration_s: float) -> None:
        self.max_duration_s = max_duration_s
        self.used_s = 0.0
        self.operator_wait_s = 0.0
        self._last_stamp_s: float | None = None

    def spent(self, stamp_s: float, waiting: bool) -> bool:
        """Count the time since the last tick (as a wait or as the procedure's); whether the budget is spent."""
        if self._last_stamp_s is not None:
            dt = max(stamp_s - self._last_stamp_s, 0.0)
            if waiting:
                self.operator_wait_s += dt
            else:
                self.used_s += dt
        self._last_stamp_s = stamp_s
        return self.used_s > self.max_duration_s

    def describe(self) -> str:
        text = f"time budget of {self.max_duration_s:g} s spent"
        if self.operator_wait_s > 0.0:
            text += f" (not counting {self.operator_wait_s:.1f} s waiting for a goal)"
        return text


def _waits_for_operator(root: py_trees.behaviour.Behaviour) -> bool:
    """Whether the running skill (the tree's tip) is waiting for a person."""
    tip = root.tip()
    return bool(getattr(tip, "waiting_for_operator", False)) and tip is not None \
        and tip.status == py_trees.common.Status.RUNNING


def _note_failures(root: py_trees.behaviour.Behaviour, failures: dict[str, str]) -> None:
    """Add the nodes under `root` that failed this tick (the root aside), with their feedback."""
    for node in root.iterate():
        if node is not root and node.status == py_trees.common.Status.FAILURE and node.name not in failures:
            failures[node.name] = node.feedback_message or "failed"


def _completed(failures: dict[str, str]) -> str:
    """The abort policy's outcome when it succeeded: "completed", or which of its nodes failed on the way
    (a guard that found the robot unsafe, a retract that faulted), so a fallback is never silent."""
    if not failures:
        return "completed"
    return "completed by a fallback, after " + "; ".join(f"{name}: {why}" for name, why in failures.items())
