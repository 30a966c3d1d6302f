"""`bench sim`: how fast the simulator runs in lockstep with rendering, driven by a scripted Zenoh client.

Also home of `SimClient`, the small lockstep client the bench and the simulator's tests use: it sends the
command for the current state seq and waits for the next state (which arrives after its frame and truth).
The simulator runs as a child process (`python -m sim`): rvc_bt never imports `sim`.
"""

from __future__ import annotations

import hashlib
import os
import statistics
import sys
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import zenoh

from rvc_bt.bench.host_speed import HostTicks, host_reference, host_shares
from rvc_bt.devices.embedded_sim import free_loopback_endpoint, start_simulator, stop_simulator
from rvc_bt.errors import DeviceError, UsageError
from rvc_bt.transport.bus import TypedPublisher, TypedSubscriber, query
from rvc_bt.transport.codec import EStop, Frame, JsonMessage, RobotCommand, RobotState
from rvc_bt.transport.frame_timing import frame_due, wait_frame_stamped
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, open_session

CONTROL_PERIOD_S = 1.0 / 60.0
FRAME_RATE_HZ = 30.0  # the simulated camera's frame rate (camera info); frames fall on these stamps


def frame_digest(frame: Frame) -> str:
    """SHA-256 of a frame's header and pixels (equal digests: byte-identical frames)."""
    h = hashlib.sha256(repr((frame.seq, frame.stamp_s, frame.width, frame.height, frame.encoding,
                             frame.px_per_mm)).encode())
    h.update(frame.image.tobytes())
    return h.hexdigest()


@dataclass
class _Chain:
    """A scripted lockstep run in progress (`SimClient.run_script`)."""

    dq_for: Callable[[int], Sequence[float]]
    start_seq: int
    next_seq: int  # the state seq the next command answers
    end_seq: int  # the state seq that ends the run
    done: threading.Event = field(default_factory=threading.Event)


class SimClient:
    """A lockstep client of the simulator: one `step(dq)` per control step; close() always.

    Keeps every truth record and a digest of every frame (for determinism checks), plus the last frame;
    `keep_states` also keeps every state as it arrived (`state_log`, idle repeats included).
    The simulator repeats its current frame and state while idle; repeated frames (same seq) are dropped here.
    """

    def __init__(self, connect: Sequence[str], ns: str = "rvc", keep_frames: bool = False,
                 digest_frames: bool = True, keep_states: bool = False) -> None:
        self.keys = Keys(ns)
        self.session: zenoh.Session = open_session(TransportConfig(connect=tuple(connect), ns=ns))
        self._lock = threading.Lock()
        self._truth_arrived = threading.Condition(self._lock)
        self._frame_arrived = threading.Condition(self._lock)
        self.truths: list[dict[str, Any]] = []
        self.frame_digests: list[str] = []
        self.frames: list[Frame] = []
        self.last_frame: Frame | None = None
        self._keep_frames = keep_frames
        self._keep_states = keep_states
        self.state_log: list[RobotState] = []
        self._digest_frames = digest_frames
        self.frame_count = 0
        self._chain: _Chain | None = None
        self.states = TypedSubscriber(self.session, self.keys.robot_state, RobotState, self._on_state)
        self.frame_sub = TypedSubscriber(self.session, self.keys.frame, Frame, self._on_frame)
        self.truth_sub = TypedSubscriber(self.session, self.keys.sim_truth, JsonMessage, self._on_truth)
        # Never dropped in a full transmit queue (Zenoh's default drops after ~1 ms): the simulator waits for
        # each command, and a lost one stalls the lockstep run (as the executive's DeviceLink).
        self.commands = TypedPublisher(self.session, self.keys.robot_command, express=True, reliable_delivery=True)
        self.estops = TypedPublisher(self.session, self.keys.estop, express=True, reliable_delivery=True)
        self.raw_commands = self.commands  # put_raw for garbage tests

    def _on_frame(self, frame: Frame) -> None:
        with self._lock:
            if self.last_frame is not None and frame.seq == self.last_frame.seq:
                return  # the simulator repeats its current frame while idle: keep one
        digest = frame_digest(frame) if self._digest_frames else ""
        with self._lock:
            self.frame_count += 1
            if self._digest_frames:
                self.frame_digests.append(digest)
            self.last_frame = frame
            if self._keep_frames:
                self.frames.append(frame)
            self._frame_arrived.notify_all()

    def _on_truth(self, truth: JsonMessage) -> None:
        if truth.kind == "truth":
            with self._truth_arrived:
                self.truths.append(truth.data)
                self._truth_arrived.notify_all()
            self._advance_chain()

    def _on_state(self, state: RobotState) -> None:
        if self._keep_states:
            with self._lock:
                self.state_log.append(state)
        self._advance_chain()

    def _advance_chain(self) -> None:
        """`run_script`: once the state and truth of the step the chain waits for are both in, send the
        next command from this (Zenoh) thread, with no hand-over to another thread."""
        chain = self._chain
        if chain is None:
            return
        state = self.states.latest()
        with self._lock:
            if chain.done.is_set() or state is None or state.seq != chain.next_seq:
                return
            if chain.next_seq > chain.start_seq and (  # the starting state's truth may predate this client
                    not self.truths or int(self.truths[-1].get("step", -1)) < chain.next_seq):
                return
            seq = chain.next_seq
            chain.next_seq += 1
            if seq == chain.end_seq:
                chain.done.set()
                return
        self.command(seq, state.stamp_s, chain.dq_for(seq))

    def wait_truth(self, step: int, timeout_s: float) -> bool:
        """Block until the truth record of `step` (or a later one) has arrived; False on timeout."""
        with self._truth_arrived:
            return self._truth_arrived.wait_for(
                lambda: bool(self.truths) and int(self.truths[-1].get("step", -1)) >= step, timeout_s)

    def wait_frame_seq(self, seq: int, timeout_s: float) -> bool:
        """Block until frame `seq` (or a later one) has been received and counted; False on timeout."""
        with self._frame_arrived:
            return self._frame_arrived.wait_for(
                lambda: self.last_frame is not None and self.last_frame.seq >= seq, timeout_s)

    def frame_for(self, state: RobotState, timeout_s: float = 10.0) -> Frame | None:
        """The frame of `state`'s step when one is due (waited for: the device publishes a step's frame
        right after its state), else the latest frame; None when a due frame does not come in time."""
        if not frame_due(state.stamp_s, FRAME_RATE_HZ):
            with self._lock:
                return self.last_frame
        return wait_frame_stamped(self.frame_sub, state.stamp_s, timeout_s)

    def wait_ready(self, timeout_s: float = 20.0) -> RobotState:
        """Block until the simulator's state arrives (it re-publishes every 0.2 s while waiting)."""
        state = self.states.wait_first(timeout_s)
        if state is None:
            raise DeviceError(f"simulator: no robot_state on {self.keys.robot_state!r} within {timeout_s} s")
        return state

    def control(self, op: str, timeout_s: float = 10.0, **data: Any) -> dict[str, Any]:
        """Ask the sim_control queryable (`status`, `scene`, `reset`); returns the reply's data."""
        reply = query(self.session, self.keys.sim_control, JsonMessage, timeout_s,
                      request=JsonMessage(kind="sim_control", data={"op": op, **data}))
        return reply.data

    def command(self, seq: int, stamp_s: float, dq: Sequence[float], deadline_s: float | None = None) -> None:
        """Publish one command (deadline defaults to 3 control periods after `stamp_s`)."""
        deadline = stamp_s + 3 * CONTROL_PERIOD_S if deadline_s is None else deadline_s
        self.commands.put(RobotCommand(seq=seq, stamp_s=stamp_s, deadline_s=deadline,
                                       dq=tuple(float(v) for v in dq), sender="sim-client"))

    def step(self, dq: Sequence[float], deadline_s: float | None = None,
             timeout_s: float = 10.0) -> RobotState:
        """Send the command for the current state and wait for the next state (lockstep)."""
        state = self.states.latest()
        if state is None:
            state = self.wait_ready(timeout_s)
        self.command(state.seq, state.stamp_s, dq, deadline_s)
        target = state.seq + 1
        nxt = self.states.wait_for(lambda s: s.seq == target, timeout_s)
        if nxt is None:
            raise DeviceError(f"simulator: no robot_state seq {target} within {timeout_s} s after command "
                              f"seq {state.seq}")
        # Truth travels on its own key; ordering across keys is not guaranteed, so wait for this step's.
        if not self.wait_truth(target, timeout_s):
            raise DeviceError(f"simulator: no truth record for step {target} within {timeout_s} s")
        return nxt

    def run_script(self, dq_for: Callable[[int], Sequence[float]], steps: int, timeout_s: float = 60.0) -> RobotState:
        """Lockstep for `steps` steps, `dq_for(seq)` the command for state `seq`; blocks until the last state.

        Like `steps` calls of `step`, but each command goes out from the Zenoh callback that completes the
        previous step (its state and truth both in) instead of waking this thread for each step.
        """
        start = self.states.latest()
        if start is None:
            start = self.wait_ready(timeout_s)
        chain = _Chain(dq_for=dq_for, start_seq=start.seq, next_seq=start.seq, end_seq=start.seq + steps)
        self._chain = chain
        try:
            self._advance_chain()  # the first command (the current state and truth are already in)
            if not chain.done.wait(timeout_s):
                raise DeviceError(f"simulator: lockstep script stalled at state seq {chain.next_seq} "
                                  f"(started at {start.seq}, {steps} steps) within {timeout_s} s")
        finally:
            self._chain = None
        last = self.states.latest()
        assert last is not None
        return last

    def estop(self, engaged: bool) -> None:
        """Engage or release the e-stop."""
        self.estops.put(EStop(engaged=engaged, source="sim-client", stamp_s=time.time()))

    def close(self) -> None:
        """Undeclare everything and close the session."""
        for item in (self.states, self.frame_sub, self.truth_sub, self.commands, self.estops):
            item.close()
        self.session.close()


def bench_sim(seed: int, duration_s: float, *, render: bool = True) -> dict[str, Any]:
    """Drive the simulator in lockstep with rendering for `duration_s` simulated seconds.

    A scripted client sends a slow descent (then a hold) and waits for each state. Returns
    `realtime_factor` (simulated s per wall s), `frames_per_s` (frames received per wall s), the step and
    frame counts and the wall time. Starts and stops its own simulator on a free loopback port;
    `render=False` runs it physics-only (`--no-render`) to separate rendering from the rest.
    """
    endpoint = free_loopback_endpoint()
    proc = start_simulator(["--seed", str(seed), "--listen", endpoint, *([] if render else ["--no-render"])])
    client: SimClient | None = None
    try:
        client = SimClient([endpoint], digest_frames=False)  # hashing 0.9 MB a frame would bench the client
        client.wait_ready()
        if render:  # a fresh simulator's frame 0 follows its state 0: count from after it (`frames`: the run's)
            client.wait_frame_seq(0, timeout_s=5.0)
        steps = max(1, round(duration_s / CONTROL_PERIOD_S))
        descent = [0.0, 0.0, -0.3e-3, 0.0, 0.0]
        hold = [0.0] * 5
        frames_before = client.frame_count
        sim_cpu_before, own_cpu_before = process_cpu_s(proc.pid), time.process_time()
        threads_before = thread_cpu_s(proc.pid)
        host_before = HostTicks.read()
        start = time.perf_counter()
        client.run_script(lambda seq: descent if seq < steps // 2 else hold, steps)
        if render:  # the last step's frame follows its state on the wire: the run ends when it is in
            client.wait_frame_seq(int(client.truths[-1]["frame_seq"]), timeout_s=5.0)
        wall = time.perf_counter() - start
        sim_cpu_after, own_cpu_after = process_cpu_s(proc.pid), time.process_time()
        threads = thread_shares(threads_before, thread_cpu_s(proc.pid), wall)
        host = host_shares(host_before, HostTicks.read(), _CLOCK_TICKS_PER_S, wall)
        frames = client.frame_count - frames_before
        sim_s = steps * CONTROL_PERIOD_S
        sim_cpu = None if sim_cpu_before is None or sim_cpu_after is None else sim_cpu_after - sim_cpu_before
        client_share = (own_cpu_after - own_cpu_before) / wall
        busy = host["busy_cores"]
        # what the rest of the machine kept busy meanwhile: a bench beside a test suite measures the suite too
        others = None if busy is None or sim_cpu is None else max(0.0, busy - sim_cpu / wall - client_share)
        return {"realtime_factor": sim_s / wall, "frames_per_s": frames / wall, "steps": steps,
                "frames": frames, "sim_s": sim_s, "wall_s": wall, "seed": seed, "render": render,
                "simulator_cpu_share": None if sim_cpu is None else sim_cpu / wall,
                "client_cpu_share": client_share, "other_processes_cpu_share": others,
                "host_steal_share": host["steal_share"], "host_busy_cores": busy, "simulator_threads": threads}
    finally:
        if client is not None:
            client.close()
        stop_simulator(proc)


def thread_cpu_s(pid: int) -> dict[int, tuple[str, float]] | None:
    """CPU seconds (user + system) of each thread of process `pid` so far, by thread id, with the thread's
    name; None where /proc has no such process. A thread that ends between listing and reading is left out."""
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return None
    out: dict[int, tuple[str, float]] = {}
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/stat", encoding="utf-8", errors="replace") as fh:
                text = fh.read()
        except OSError:
            continue
        out[int(tid)] = (text[text.index("(") + 1:text.rindex(")")], _stat_cpu_s(text))
    return out


THREAD_MIN_SHARE = 0.01  # threads below this share of a core are left out of `simulator_threads`


def thread_shares(before: dict[int, tuple[str, float]] | None, after: dict[int, tuple[str, float]] | None,
                  wall_s: float) -> list[dict[str, Any]] | None:
    """The cores each thread kept busy between two `thread_cpu_s` readings, busiest first (threads above
    THREAD_MIN_SHARE): which thread a factor waits for (the lockstep thread is the critical path), and
    what else burns CPU beside it (a spinning thread pool). None when either reading is missing."""
    if before is None or after is None or wall_s <= 0.0:
        return None
    busy = sorted(((cpu - before.get(tid, (name, 0.0))[1]) / wall_s, tid, name)
                  for tid, (name, cpu) in after.items())
    return [{"tid": tid, "name": name, "cpu_share": share} for share, tid, name in reversed(busy)
            if share >= THREAD_MIN_SHARE]


def process_cpu_s(pid: int) -> float | None:
    """CPU seconds (user + system, all threads) process `pid` has used so far; None where /proc has no such
    entry (not Linux, or the process is gone)."""
    try:
        with open(f"/proc/{pid}/stat", encoding="utf-8", errors="replace") as fh:
            return _stat_cpu_s(fh.read())
    except OSError:
        return None


def _stat_cpu_s(stat: str) -> float:
    """utime + stime (fields 14, 15) of a /proc stat line, in seconds."""
    fields = stat.rsplit(")", 1)[1].split()  # after "pid (comm)": state is field 3
    return (int(fields[11]) + int(fields[12])) / _CLOCK_TICKS_PER_S


_CLOCK_TICKS_PER_S = float(os.sysconf("SC_CLK_TCK")) if hasattr(os, "sysconf") else 100.0
TARGET_REALTIME_FACTOR = 10.0  # the floor of issue 3: simulated seconds per wall second, rendering


def bench_sim_runs(seed: int, duration_s: float, repeats: int = 3) -> dict[str, Any]:
    """`repeats` runs of `bench_sim` with rendering (each on its own simulator) and one physics-only run.

    Reports the median realtime factor (a shared host swings single runs by ±20 %), every run's value, the
    physics-only factor and the share of wall time rendering takes, and whether the median meets
    `TARGET_REALTIME_FACTOR`.
    """
    if repeats < 1:
        raise UsageError(f"bench sim: --repeat must be at least 1, got {repeats}")
    host_before = host_reference()
    runs = [bench_sim(seed, duration_s) for _ in range(repeats)]
    physics = bench_sim(seed, duration_s, render=False)
    host_after = host_reference()
    factors = [r["realtime_factor"] for r in runs]
    median = statistics.median(factors)
    return {"realtime_factor": median, "realtime_factor_runs": factors, "realtime_factor_min": min(factors),
            "realtime_factor_max": max(factors),
            "frames_per_s": statistics.median(r["frames_per_s"] for r in runs),
            "physics_only_realtime_factor": physics["realtime_factor"],
            "render_share_of_wall": max(0.0, 1.0 - median / physics["realtime_factor"]),
            "target_realtime_factor": TARGET_REALTIME_FACTOR, "target_met": median >= TARGET_REALTIME_FACTOR,
            "steps": runs[0]["steps"], "frames": runs[0]["frames"], "sim_s": runs[0]["sim_s"], "seed": seed,
            "repeats": repeats, "runs": runs, "physics_only_run": physics,
            "simulator_cpu_share": _median_or_none(r["simulator_cpu_share"] for r in runs),
            "simulator_threads": _median_run(runs)["simulator_threads"],
            "client_cpu_share": statistics.median(r["client_cpu_share"] for r in runs),
            "host_steal_share": _median_or_none(r["host_steal_share"] for r in runs),
            "host_busy_cores": _median_or_none(r["host_busy_cores"] for r in runs),
            "other_processes_cpu_share": _median_or_none(r["other_processes_cpu_share"] for r in runs),
            "host_reference": {"before": host_before, "after": host_after}}


OTHERS_NOTE_CORES = 0.25  # other processes above this share of a core: the factor measures a shared machine
STEAL_NOTE_SHARE = 0.05  # hypervisor steal above this share of CPU time: the same, one level down


HOST_DRIFT_NOTE = 0.2  # the host reference's Python loop this much slower or faster after the runs
SECOND_THREAD_NOTE_CORES = 0.2  # a simulator thread beside the busiest one above this: something spins


def shared_machine_notes(other_cores: float | None, steal_share: float | None,
                         loop_ms: tuple[float, float] | None = None,
                         threads: Sequence[dict[str, Any]] | None = None) -> list[str]:
    """What to tell the reader when the runs shared the machine (with other processes, or the VM's host), or
    when the host itself ran at another speed after the runs than before (`loop_ms`: the host reference's
    Python loop before and after; a VM's host can slow it by half with no steal to show for it), or when a
    simulator thread besides the lockstep one kept a core busy (`threads`: `simulator_threads`; OpenCV's
    pool spun like that until session 13)."""
    notes = []
    if threads and len(threads) > 1 and threads[1]["cpu_share"] > SECOND_THREAD_NOTE_CORES:
        second = threads[1]
        notes.append(f"a second simulator thread ({second['name']} {second['tid']}) kept "
                     f"{second['cpu_share']:.2f} of a core busy beside the lockstep thread: a thread pool "
                     f"spinning? (docs/sim.md, \"OpenCV on one thread\")")
    if other_cores is not None and other_cores > OTHERS_NOTE_CORES:
        notes.append(f"other processes kept {other_cores:.2f} of a core busy during the runs: this factor "
                     f"measures a shared machine (run it with nothing else running to measure the simulator)")
    if steal_share is not None and steal_share > STEAL_NOTE_SHARE:
        notes.append(f"the hypervisor took {100 * steal_share:.0f} % of the CPU time for other machines")
    if loop_ms is not None and min(loop_ms) > 0 and max(loop_ms) / min(loop_ms) > 1.0 + HOST_DRIFT_NOTE:
        before, after = loop_ms
        notes.append(f"the host ran the same Python loop in {before:.1f} ms before the runs and {after:.1f} ms "
                     f"after: its speed changed while measuring (compare factors only at like host references)")
    return notes


def _median_run(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The run whose realtime factor is the median (the lower middle one for an even count)."""
    ordered = sorted(runs, key=lambda r: r["realtime_factor"])
    return ordered[(len(ordered) - 1) // 2]


def _median_or_none(values: Iterable[float | None]) -> float | None:
    known = [v for v in values if v is not None]
    return statistics.median(known) if known else None


if __name__ == "__main__":
    import json

    print(json.dumps(bench_sim(int(sys.argv[1]) if len(sys.argv) > 1 else 0,
                               float(sys.argv[2]) if len(sys.argv) > 2 else 5.0,
                               render="--no-render" not in sys.argv), indent=2))
