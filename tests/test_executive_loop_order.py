"""The executive loop's order within a tick: the command is published before anything it does not need
(snapshot, the on_tick hook, garbage collection), and no automatic GC runs on the frame → command path.
Real py_trees, RobotLink, SnapshotStream and Executive; the device link and publisher are small fakes."""

from __future__ import annotations

import gc
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import py_trees

from rvc_bt.executive.robot_link import RobotLink
from rvc_bt.executive.runner import Executive
from rvc_bt.executive.snapshot import SnapshotStream
from rvc_bt.transport.codec import Frame, RobotCommand, RobotState

N_JOINTS = 5


@dataclass
class Journal:
    events: list[str] = field(default_factory=list)
    gc_enabled_in_tick: list[bool] = field(default_factory=list)


@dataclass
class JournalPublisher:
    journal: Journal
    sent: list[RobotCommand] = field(default_factory=list)

    def put(self, message: Any, **_kw: Any) -> None:
        self.sent.append(message)
        self.journal.events.append(f"command {message.seq}")


class FakeFrames:
    def latest(self) -> Frame | None:
        return None


class FakeLink:
    """States seq 0, 1, 2, … at 60 Hz; a frame on every second state (30 Hz)."""

    def __init__(self, journal: Journal) -> None:
        self.journal = journal
        self.frames = FakeFrames()

    def wait_state(self, after_seq: int, _timeout_s: float, resend: object = None) -> RobotState:
        seq = after_seq + 1
        self.journal.events.append(f"state {seq}")
        return RobotState(seq=seq, stamp_s=seq / 60.0, q=(0.0,) * N_JOINTS, dq=(0.0,) * N_JOINTS, mode="ok")

    def wait_frame(self, min_stamp_s: float, _timeout_s: float) -> Frame | None:
        seq = round(min_stamp_s * 30.0)
        return Frame(seq=seq, stamp_s=min_stamp_s, width=4, height=4, encoding="mono8", px_per_mm=100.0,
                     image=np.zeros((4, 4), np.uint8))


class Move(py_trees.behaviour.Behaviour):
    """Commands a velocity for `ticks` ticks, then succeeds; notes whether automatic GC was on."""

    def __init__(self, robot: RobotLink, journal: Journal, ticks: int) -> None:
        super().__init__("move")
        self.robot, self.journal, self.left = robot, journal, ticks

    def update(self) -> py_trees.common.Status:
        self.journal.gc_enabled_in_tick.append(gc.isenabled())
        self.left -= 1
        self.robot.command(np.full(N_JOINTS, 1e-4), reason="move")
        self.feedback_message = f"{self.left} ticks left"  # changes every tick: a snapshot every tick
        return py_trees.common.Status.SUCCESS if self.left <= 0 else py_trees.common.Status.RUNNING


def _executive(journal: Journal, ticks: int, on_state: Any = None) -> tuple[Executive, JournalPublisher]:
    publisher = JournalPublisher(journal)
    robot = RobotLink(publisher, N_JOINTS)  # type: ignore[arg-type]
    root = Move(robot, journal, ticks)
    snapshots = SnapshotStream(root, lambda data: journal.events.append(f"snapshot {data['tick']}"), "t", "test")

    def on_frame(frame: Frame, _state: RobotState) -> None:
        journal.events.append(f"frame {frame.seq}")

    def on_tick(tick: int, _state: RobotState, command: RobotCommand | None, _entries: dict) -> None:
        assert command is not None
        journal.events.append(f"hook {tick}")

    executive = Executive(root, FakeLink(journal), robot, on_frame, snapshots, dict, frame_rate_hz=30.0,  # type: ignore[arg-type]
                          on_tick=on_tick, on_state=on_state)
    return executive, publisher


def test_each_tick_publishes_its_command_before_the_snapshot_and_the_hook() -> None:
    journal = Journal()
    executive, publisher = _executive(journal, ticks=4)
    outcome = executive.run(max_duration_s=10.0)
    assert outcome.success
    assert journal.events[:9] == ["state 0", "frame 0", "command 0", "snapshot 1", "hook 1",
                                  "state 1", "command 1", "snapshot 2", "hook 2"]
    for tick in range(1, 5):
        seq = tick - 1
        assert journal.events.index(f"command {seq}") < journal.events.index(f"snapshot {tick}") \
            < journal.events.index(f"hook {tick}")
    assert [c.dq[0] for c in publisher.sent[:4]] == [1e-4] * 4


def test_no_automatic_gc_inside_a_tick_and_gc_is_restored_after_the_run() -> None:
    journal = Journal()
    executive, _ = _executive(journal, ticks=3)
    executive.run(max_duration_s=10.0)
    assert journal.gc_enabled_in_tick == [False, False, False]
    assert gc.isenabled()
    assert gc.get_freeze_count() == 0


def test_the_state_hook_runs_before_the_frame_is_awaited() -> None:
    """`on_state` (the MPC's preparation) overlaps the frame's transfer: after begin_tick, before the frame."""
    journal = Journal()
    seen: list[tuple[int, bool]] = []
    holder: list[Executive] = []

    def on_state(state: RobotState) -> None:
        seen.append((state.seq, holder[0].robot.state is state))  # begin_tick ran: the link has the state
        journal.events.append(f"prepare {state.seq}")

    executive, _ = _executive(journal, ticks=3, on_state=on_state)
    holder.append(executive)
    executive.run(max_duration_s=10.0)
    assert journal.events[:4] == ["state 0", "prepare 0", "frame 0", "command 0"]
    assert journal.events[6:8] == ["state 1", "prepare 1"]
    assert seen[:3] == [(0, True), (1, True), (2, True)]


class Done(py_trees.behaviour.Behaviour):
    """An abort policy that is done at once (the real one retracts)."""

    def update(self) -> py_trees.common.Status:
        return py_trees.common.Status.SUCCESS


def _raising_hook(executive: Executive, at_tick: int, error: BaseException) -> None:
    """Make the executive's on_tick raise `error` at tick `at_tick`, after that tick's command went out."""
    inner = executive.on_tick
    assert inner is not None

    def hook(tick: int, state: RobotState, command: RobotCommand | None, entries: dict) -> None:
        inner(tick, state, command, entries)
        if tick == at_tick:
            raise error

    executive.on_tick = hook


def test_a_hook_that_raises_fails_the_trial_safely_and_runs_the_abort_policy() -> None:
    journal = Journal()
    executive, publisher = _executive(journal, ticks=50)
    executive.abort_root = Done("abort")
    _raising_hook(executive, 2, ValueError("snapshot field is not JSON"))
    outcome = executive.run(max_duration_s=10.0)
    assert outcome.status == "failure"
    assert "internal error: ValueError: snapshot field is not JSON" in outcome.reason
    assert "abort policy: completed" in outcome.reason
    # Tick 2 answered state 1 with a velocity; the halt answers the next state, 2, with zero.
    assert [(c.seq, c.dq[0]) for c in publisher.sent[:3]] == [(0, 1e-4), (1, 1e-4), (2, 0.0)]


def test_an_interrupt_after_a_tick_s_command_halts_with_the_next_seq_not_a_stale_one() -> None:
    journal = Journal()
    executive, publisher = _executive(journal, ticks=50)
    _raising_hook(executive, 2, KeyboardInterrupt())
    outcome = executive.run(max_duration_s=10.0)
    assert outcome.status == "interrupted"
    seqs = [c.seq for c in publisher.sent]
    assert seqs == sorted(set(seqs)), seqs  # never a seq the device already has a command for
    assert publisher.sent[-1].seq == 2 and publisher.sent[-1].dq == (0.0,) * N_JOINTS


class Retract(py_trees.behaviour.Behaviour):
    """An abort policy that keeps commanding a velocity (the real one retracts)."""

    def __init__(self, robot: RobotLink) -> None:
        super().__init__("retract")
        self.robot = robot

    def update(self) -> py_trees.common.Status:
        self.robot.command(np.full(N_JOINTS, 2e-4), reason="retract")
        return py_trees.common.Status.RUNNING


def test_the_abort_policy_s_last_zero_never_reuses_an_answered_seq() -> None:
    journal = Journal()
    executive, publisher = _executive(journal, ticks=50)
    executive.abort_root = Retract(executive.robot)
    _raising_hook(executive, 2, KeyboardInterrupt())  # the run: interrupted after tick 2's command
    _raising_hook(executive, 4, ValueError("a recorder bug"))  # the abort policy: fails after tick 4's command
    outcome = executive.run(max_duration_s=10.0)
    assert outcome.status == "interrupted" and "abort policy: failed (internal error: ValueError" in outcome.reason
    sent = [(c.seq, c.dq[0]) for c in publisher.sent]
    assert [seq for seq, _ in sent] == list(range(len(sent))), sent  # one command per state, none repeated
    assert sent[-2:] == [(4, 2e-4), (5, 0.0)]  # the retract's last velocity, then the zero for the next state
