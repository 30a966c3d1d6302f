"""The simulator device process over real Zenoh: `python -m sim` as a child, a test session connected."""

from __future__ import annotations

import hashlib
import json
import math
import os
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Sequence

import numpy as np
import pytest
from zenoh_util import loopback_endpoint, wait_until

from rvc_bt.bench.sim_bench import (
    TARGET_REALTIME_FACTOR,
    SimClient,
    bench_sim_runs,
    process_cpu_s,
    start_simulator,
    stop_simulator,
    thread_cpu_s,
    thread_shares,
)
from rvc_bt.errors import UsageError
from rvc_bt.model.description import RobotDescription
from rvc_bt.transport.bus import query
from rvc_bt.transport.codec import CameraInfo, EStop, Frame, JsonMessage, RobotCommand, RobotState, decode, encode
from sim.server import SimConfig, SimServer

DT = 1.0 / 60.0
DOWN = (0.0, 0.0, -1e-3, 0.0, 0.0)
STILL = (0.0,) * 5


class Sim:
    """A running simulator child and a connected client; `close` stops both and returns the exit code."""

    def __init__(self, *args: str, keep_states: bool = False) -> None:
        self.endpoint = loopback_endpoint()
        self.proc = start_simulator(["--listen", self.endpoint, *args])
        try:
            self.client = SimClient([self.endpoint], keep_states=keep_states)
            self.client.wait_ready()
        except BaseException:
            stop_simulator(self.proc)
            raise

    def close(self) -> int:
        try:
            self.client.close()
        finally:
            code = stop_simulator(self.proc)
        return code


@pytest.fixture
def physics_sim() -> Iterator[Sim]:
    """Lockstep simulator without rendering (fast): robot, tissue and truth only."""
    sim = Sim("--seed", "3", "--no-render")
    try:
        yield sim
    finally:
        sim.close()


def wait_truth_step(client: SimClient, step: int, timeout_s: float = 5.0) -> dict:
    assert wait_until(lambda: any(t["step"] == step for t in client.truths), timeout_s), f"no truth {step}"
    return next(t for t in client.truths if t["step"] == step)


def scripted_command(k: int) -> tuple[float, ...]:
    return DOWN if k % 3 else (1e-3, 0.0, -0.5e-3, 0.0, 0.0)


def scripted_run(seed: int, steps: int, chained: bool = False) -> tuple[list[str], list[str]]:
    """Frames (digests) and truth (canonical JSON) of a short scripted descent with rendering; `chained`
    drives it with `SimClient.run_script` (commands sent from the client's callbacks) instead of `step`."""
    sim = Sim("--seed", str(seed))
    try:
        client = sim.client
        if chained:
            assert client.run_script(scripted_command, steps).seq == steps
        else:
            for k in range(steps):
                client.step(scripted_command(k))
        wait_truth_step(client, steps)
        assert wait_until(lambda: len(client.frame_digests) >= steps // 2 + 1, 5.0)
        truths = sorted(client.truths, key=lambda t: t["step"])
        return list(client.frame_digests), [json.dumps(t, sort_keys=True) for t in truths]
    finally:
        assert sim.close() == 0


def test_same_seed_gives_identical_frames_and_truth() -> None:
    frames_a, truth_a = scripted_run(seed=5, steps=12)
    frames_b, truth_b = scripted_run(seed=5, steps=12, chained=True)
    assert len(frames_a) == 7 and len(truth_a) == 12  # frames 0..6 (frame 0 repeated while idle); truth 1..12
    assert frames_a == frames_b
    assert truth_a == truth_b


def test_serves_description_camera_info_and_scene(physics_sim: Sim) -> None:
    client = physics_sim.client
    description = query(client.session, client.keys.robot_description, RobotDescription, 5.0)
    assert "needle_tip" in description.urdf and len(description.accel_limits) == 5
    np.testing.assert_allclose(description.trocar_m, (-7.713e-3, 0.0, 21.19e-3), atol=0.01e-3)
    info = query(client.session, client.keys.camera_info, CameraInfo, 5.0)
    assert (info.width, info.height, info.px_per_mm, info.frame_rate_hz) == (640, 480, 136.33, 30.0)
    scene = client.control("scene", n=5)
    assert scene["seed"] == 3 and len(scene["veins"]) >= 2 and len(scene["goal_candidates_px"]) == 5
    vein = scene["veins"][0]
    assert len(vein["centreline_m"]) == len(vein["radius_m"]) and vein["puncture_force_n"] > 0
    status = client.control("status")
    assert status["step"] == 0 and status["mode"] == "stopped" and status["seed"] == 3
    assert status["opencv_threads"] == 1  # no spinning pool beside the renderer (rvc_bt.opencv_threads)


def goal_stage_target(client: SimClient) -> tuple[float, float]:
    """Stage (x, y) that puts the tip over the first goal candidate (pure stage translation)."""
    u, v = client.control("scene", n=1)["goal_candidates_px"][0]
    px_per_m = 136.33e3
    goal = np.array([(u - 319.5) / px_per_m, (239.5 - v) / px_per_m])
    client.step(STILL)
    home_tip = np.array(wait_truth_step(client, 1)["nominal_tip_m"][:2])
    dx, dy = goal - home_tip
    return float(dx), float(dy)


def test_lowering_onto_a_vein_gives_contact_then_puncture(physics_sim: Sim) -> None:
    client = physics_sim.client
    target_x, target_y = goal_stage_target(client)
    state = client.states.latest()
    assert state is not None
    events: list[dict] = []
    for k in range(900):
        q = state.q
        vx = float(np.clip(6.0 * (target_x - q[0]), -3e-3, 3e-3))
        vy = float(np.clip(6.0 * (target_y - q[1]), -3e-3, 3e-3))
        aligned = abs(target_x - q[0]) < 2e-6 and abs(target_y - q[1]) < 2e-6
        vz = -0.4e-3 if aligned or k > 200 else 0.0
        state = client.step((vx, vy, vz, 0.0, 0.0))
        truth = wait_truth_step(client, state.seq)
        events += truth["events"]
        if any(e["type"] == "puncture" for e in events):
            break
    kinds = [e["type"] for e in events]
    assert kinds[:2] == ["contact", "puncture"], kinds
    contact, puncture = events[0], events[1]
    assert contact["vein"] is not None and puncture["vein"] == contact["vein"]
    assert puncture["stamp_s"] > contact["stamp_s"]
    assert puncture["force_n"] > 1e-3  # at least the weakest wall of the generator (1.5 mN)
    final = wait_truth_step(client, state.seq)
    assert final["needle_state"] == "in_lumen"
    assert final["metrics"]["counts"]["puncture"] == 1 and final["metrics"]["z_travel_after_contact_m"] > 0
    assert "tissue_damage" not in kinds


def move_down(client: SimClient, steps: int) -> None:
    for _ in range(steps):
        client.step(DOWN, timeout_s=5.0)


def test_lockstep_expired_deadline_stops_the_robot(physics_sim: Sim) -> None:
    client = physics_sim.client
    move_down(client, 20)
    state = client.states.latest()
    assert state is not None and state.dq[2] < 0 and state.mode == "ok"
    stale = client.step(DOWN, deadline_s=state.stamp_s)  # expires before it would act
    assert stale.dq[2] < 0  # the previous command still acts (one step of device latency)
    stopped = client.step(DOWN, deadline_s=stale.stamp_s)
    assert stopped.dq == STILL and stopped.mode == "stopped"


def test_lockstep_estop_latches_until_reset(physics_sim: Sim) -> None:
    client = physics_sim.client
    move_down(client, 10)
    client.estop(True)
    state = client.states.wait_for(lambda s: s.mode == "estopped", 2.0)
    assert state is not None and state.dq == STILL
    q = state.q
    for _ in range(5):
        state = client.step(DOWN)
        assert state.mode == "estopped" and state.dq == STILL and state.q == q
    assert state.rejected_commands >= 5
    client.estop(False)
    assert client.states.wait_for(lambda s: s.mode == "stopped", 2.0) is not None
    client.step(DOWN)
    state = client.step(DOWN)
    assert state.mode == "ok" and state.dq[2] < 0


def test_garbage_and_bad_commands_do_not_crash_it(physics_sim: Sim) -> None:
    client = physics_sim.client
    client.commands.put_raw(b"not a payload")
    client.commands.put_raw(encode(RobotCommand(seq=0, stamp_s=0.0, deadline_s=1.0, dq=(math.nan,) * 5,
                                                sender="t"), unchecked=True))
    client.commands.put_raw(encode(JsonMessage(kind="x", data={})))  # the wrong message type
    assert wait_until(lambda: client.control("status")["malformed"]["robot_command"] >= 3, 5.0)
    client.command(seq=0, stamp_s=0.0, dq=(0.0, 0.0))  # well-formed, wrong length: the robot rejects it
    client.command(seq=7, stamp_s=0.0, dq=DOWN)  # not the current step: ignored
    state = client.states.wait_for(lambda s: s.seq == 1 and s.rejected_commands >= 1, 5.0)
    assert state is not None
    state = client.step(DOWN)
    assert state.seq == 2 and state.rejected_commands >= 2
    assert physics_sim.proc.poll() is None


def test_duplicate_and_stale_commands_never_step_it(physics_sim: Sim) -> None:
    client = physics_sim.client
    client.command(seq=0, stamp_s=0.0, dq=DOWN)
    client.command(seq=0, stamp_s=0.0, dq=DOWN)  # a re-sent copy: the first one stepped, this one is stale
    assert client.states.wait_for(lambda s: s.seq == 1, 5.0) is not None
    assert wait_until(lambda: client.control("status")["ignored_commands"] == 1, 5.0)
    assert client.step(DOWN).seq == 2
    status = client.control("status")
    assert status["step"] == 2 and status["ignored_commands"] == 1
    assert [t["step"] for t in client.truths if t["step"] > 0] == [1, 2]  # one truth per step, in order


def test_run_script_steps_once_per_state(physics_sim: Sim) -> None:
    client = physics_sim.client
    seqs: list[int] = []

    def command(seq: int) -> tuple[float, ...]:
        seqs.append(seq)
        return DOWN

    last = client.run_script(command, 30)
    assert last.seq == 30 and last.dq[2] < 0 and seqs == list(range(30))
    assert [t["step"] for t in client.truths if t["step"] > 0] == list(range(1, 31))
    assert client.control("status")["ignored_commands"] == 0
    assert client.run_script(lambda _seq: STILL, 3).seq == 33  # continues from the current state


def test_estop_applies_while_it_waits_and_blocks_the_script(physics_sim: Sim) -> None:
    client = physics_sim.client
    client.run_script(lambda _seq: DOWN, 5)
    client.estop(True)
    state = client.states.wait_for(lambda s: s.mode == "estopped", 2.0)
    assert state is not None and state.seq == 5 and state.dq == STILL  # the same step, re-published
    q = state.q
    state = client.run_script(lambda _seq: DOWN, 3)  # each command is rejected but still steps the rig
    assert state.seq == 8 and state.mode == "estopped" and state.q == q
    assert state.rejected_commands >= 3


def test_reset_gives_a_new_eye_at_home(physics_sim: Sim) -> None:
    client = physics_sim.client
    move_down(client, 5)
    status = client.control("reset", seed=11)
    assert status["seed"] == 11 and status["step"] == 0
    state = client.states.wait_for(lambda s: s.seq == 0, 5.0)
    assert state is not None and state.q == STILL
    assert client.control("scene", n=1)["seed"] == 11
    assert client.step(DOWN).seq == 1
    assert client.control("reset")["step"] == 0  # again, same seed: a second reset works as well
    assert client.states.wait_for(lambda s: s.seq == 0, 5.0) is not None
    assert client.step(DOWN).seq == 1


def test_sigterm_exits_zero() -> None:
    sim = Sim("--no-render")
    assert sim.close() == 0


def test_cli_rejects_bad_motion_with_exit_2() -> None:
    result = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "sim", "--motion", "fast"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2 and "--motion" in result.stderr


def test_motion_moves_the_eye_not_the_needle() -> None:
    sim = Sim("--no-render", "--motion", "50,1.0")
    try:
        client = sim.client
        for _ in range(15):
            client.step(STILL)
        assert len(client.truths) == 15
        truth = wait_truth_step(client, 15)
        home = wait_truth_step(client, 1)
        assert truth["nominal_tip_m"] == home["nominal_tip_m"]
        assert 20e-6 < abs(truth["eye_offset_m"][2]) <= 50e-6
    finally:
        sim.close()


@pytest.mark.slow
def test_realtime_frames_at_30_hz_and_stops_on_deadline_and_estop() -> None:
    sim = Sim("--realtime")
    try:
        client = sim.client
        time.sleep(0.5)
        n0, t0 = len(client.frame_digests), time.monotonic()
        time.sleep(3.0)
        rate = (len(client.frame_digests) - n0) / (time.monotonic() - t0)
        assert 27.0 <= rate <= 33.0, f"{rate:.1f} frames/s"
        # commands at ~60 Hz with a 50 ms deadline, then silence
        # (a loaded host can stall either process past one 50 ms deadline: the robot must be seen moving
        # during the stream, not necessarily in the very last state)
        seq, deadline, moving = 0, 0.0, None
        for _ in range(30):
            stamp = time.time()
            deadline = stamp + 0.05
            client.command(seq, stamp, DOWN, deadline_s=deadline)
            seq += 1
            time.sleep(DT)
            latest = client.states.latest()
            if latest is not None and latest.dq[2] < 0:
                moving = latest
        assert moving is not None, "the robot never moved while commands came at 60 Hz"
        stopped = client.states.wait_for(lambda s: s.dq == STILL, 1.0)
        assert stopped is not None and stopped.stamp_s - deadline <= 0.05
        # e-stop: zero velocity within 50 ms of the request, latched
        for _ in range(10):
            client.command(seq, time.time(), DOWN, deadline_s=time.time() + 0.1)
            seq += 1
            time.sleep(DT)
        sent = time.time()
        client.estop(True)
        held = client.states.wait_for(lambda s: s.mode == "estopped" and s.dq == STILL, 1.0)
        assert held is not None and held.stamp_s - sent <= 0.05
        client.command(seq, time.time(), DOWN, deadline_s=time.time() + 0.5)
        time.sleep(0.2)
        latest = client.states.latest()
        assert latest is not None and latest.mode == "estopped"
    finally:
        sim.close()


@pytest.mark.slow
def test_bench_sim_reports_the_median_factor_the_physics_only_factor_and_the_verdict() -> None:
    result = bench_sim_runs(seed=0, duration_s=1.0, repeats=2)
    run = result["runs"][0]
    assert run["steps"] == 60 and run["frames"] == 30 and run["render"]  # every frame of 1 s at 30 Hz received
    assert run["realtime_factor"] > 0 and run["frames_per_s"] > 0
    assert result["realtime_factor_runs"] == [r["realtime_factor"] for r in result["runs"]]
    assert result["realtime_factor"] == statistics.median(result["realtime_factor_runs"])
    physics = result["physics_only_run"]
    assert not physics["render"] and physics["frames"] == 0  # --no-render publishes no frame
    assert result["physics_only_realtime_factor"] == physics["realtime_factor"]
    assert result["target_met"] == (result["realtime_factor"] >= TARGET_REALTIME_FACTOR)
    # The simulator is a busy child process: it used CPU during every run, and the medians come from the runs.
    assert all(r["simulator_cpu_share"] is not None and r["simulator_cpu_share"] > 0.05 for r in result["runs"])
    assert result["simulator_cpu_share"] == statistics.median(r["simulator_cpu_share"] for r in result["runs"])
    assert result["client_cpu_share"] > 0
    # The whole machine was at least as busy as the simulator alone; steal is a share of CPU time.
    assert all(r["host_busy_cores"] >= 0.8 * r["simulator_cpu_share"] for r in result["runs"])
    assert all(0.0 <= r["host_steal_share"] <= 1.0 and r["other_processes_cpu_share"] >= 0.0 for r in result["runs"])
    assert result["host_steal_share"] == statistics.median(r["host_steal_share"] for r in result["runs"])
    for when in ("before", "after"):
        reference = result["host_reference"][when]
        assert reference["python_loop_ms"] > 0 and reference["opencv_frame_pass_ms"] > 0
    # Per thread, busiest first: the lockstep thread leads, and no thread shows more than the process used.
    for r in result["runs"]:
        threads = r["simulator_threads"]
        shares = [t["cpu_share"] for t in threads]
        assert threads and shares == sorted(shares, reverse=True) and shares[0] > 0.05
        assert sum(shares) <= r["simulator_cpu_share"] + 0.05  # /proc ticks are 10 ms: rounding only
    assert result["simulator_threads"] in [r["simulator_threads"] for r in result["runs"]]


def test_thread_cpu_s_counts_each_thread_s_own_work() -> None:
    spun, release = threading.Event(), threading.Event()

    def spin() -> None:
        deadline = time.thread_time() + 0.1  # 100 ms of this thread's CPU
        while time.thread_time() < deadline:
            pass
        spun.set()
        release.wait(5.0)

    before = thread_cpu_s(os.getpid())
    worker = threading.Thread(target=spin, name="spinner")
    worker.start()
    try:
        assert spun.wait(5.0)
        after = thread_cpu_s(os.getpid())
    finally:
        release.set()
        worker.join()
    assert before is not None and after is not None and worker.native_id in after
    assert after[worker.native_id][1] - before.get(worker.native_id, ("", 0.0))[1] >= 0.07  # 10 ms ticks
    shares = thread_shares(before, after, 0.1)
    assert shares is not None and shares == sorted(shares, key=lambda t: -t["cpu_share"])
    mine = next(t for t in shares if t["tid"] == worker.native_id)  # its OS name: Python 3.11 sets none
    assert mine["cpu_share"] >= 0.7 and isinstance(mine["name"], str) and mine["name"]
    assert thread_shares(None, after, 0.1) is None
    assert thread_cpu_s(2 ** 22 + 12345) is None


def test_process_cpu_s_counts_this_process_s_work_and_none_for_a_process_that_does_not_exist() -> None:
    before = process_cpu_s(os.getpid())
    deadline = time.process_time() + 0.05
    spins = 0
    while time.process_time() < deadline:  # 50 ms of CPU
        spins += 1
    after = process_cpu_s(os.getpid())
    assert spins > 0 and before is not None and after is not None and after - before >= 0.03
    assert process_cpu_s(2 ** 22 + 12345) is None  # above Linux's pid_max limit: never a process


def test_bench_sim_refuses_a_repeat_count_below_one_before_starting_anything() -> None:
    with pytest.raises(UsageError, match="--repeat must be at least 1, got 0"):
        bench_sim_runs(seed=0, duration_s=1.0, repeats=0)


# -- pipelining: the next step computed before its command, identical to the serial path ---------------


def approach(q: Sequence[float], k: int, target: tuple[float, float], expire: bool) -> RobotCommand:
    """The closed-loop descent onto the goal vein (as above) as a command for step k; `expire`: one whose
    deadline has already passed when it acts (the robot brakes)."""
    tx, ty = target
    vx = float(np.clip(6.0 * (tx - q[0]), -3e-3, 3e-3))
    vy = float(np.clip(6.0 * (ty - q[1]), -3e-3, 3e-3))
    aligned = abs(tx - q[0]) < 2e-6 and abs(ty - q[1]) < 2e-6
    vz = -0.4e-3 if aligned or k > 200 else 0.0
    return RobotCommand(seq=k, stamp_s=k * DT, deadline_s=k * DT + (0.0 if expire else 3 * DT),
                        dq=(vx, vy, vz, 0.0, 0.0), sender="sim-client")


class _Recorder:
    """Stands in for a publisher: keeps (key, SHA-256 of the encoded message) of every put."""

    def __init__(self, log: list[tuple[str, str]], key: str) -> None:
        self.log, self.key = log, key
        self.raw_sizes: list[int] = []  # the length of each payload put as it was

    def put(self, message: object) -> None:
        self.log.append((self.key, hashlib.sha256(encode(message)).hexdigest()))

    def put_raw(self, payload: bytearray) -> None:
        """A frame drawn into its payload: logged as what it decodes to, encoded (as `put` logs a frame)."""
        frame = decode(bytes(payload), Frame)
        assert isinstance(frame, Frame), frame
        self.raw_sizes.append(len(payload))
        self.put(frame)


class OfflineServer(SimServer):
    """The lockstep server without Zenoh: its callbacks called directly, its publishers recorded."""

    def _open(self) -> None:
        self.log: list[tuple[str, str]] = []
        self._pub_frame, self._pub_truth, self._pub_state = (  # type: ignore[assignment]
            _Recorder(self.log, key) for key in ("frame", "truth", "state"))
        self._subscribers = {}

    def state(self) -> RobotState:
        assert self._last_state is not None
        return self._last_state

    def control(self, op: str, **data: object) -> dict:
        return self._control(JsonMessage(kind="sim_control", data={"op": op, **data})).data


def offline_run(pipeline: bool, steps: int) -> tuple[list[tuple[str, str]], list[dict], dict[str, int]]:
    """A scripted descent to puncture on the in-process server, with e-stops, foreign, stale and malformed
    commands, expired deadlines, status queries and a reset in between; what it published and reported."""
    server = OfflineServer(SimConfig(seed=3, pipeline=pipeline))
    server._open()
    server._start_serving()
    u, v = server.control("scene", n=1)["goal_candidates_px"][0]
    home = server.rig.robot.needle().tip_m
    target = ((u - 319.5) / 136.33e3 - home[0], (239.5 - v) / 136.33e3 - home[1])
    statuses: list[dict] = []

    def send(seq: int, dq: Sequence[float], sender: str = "sim-client", deadline_s: float = 1.0) -> None:
        server._on_input(RobotCommand(seq=seq, stamp_s=0.0, deadline_s=deadline_s, dq=tuple(dq), sender=sender))

    for k in range(steps):
        if k in (40, 120):
            server._on_input(EStop(engaged=True, source="test", stamp_s=0.0))
            statuses.append(server.control("status"))
        if k in (43, 122):
            server._on_input(EStop(engaged=False, source="test", stamp_s=0.0))
        if k in (60, 61, 130):
            send(k, (0.0, 0.0, -5e-3, 0.0, 0.0), sender="intruder")  # rejected: never steps the rig
            statuses.append(server.control("status"))
        if k in (62, 90):
            send(k - 1, DOWN)  # a stale copy: ignored
            send(k + 3, DOWN)  # from the future: ignored
        if k == 70:
            send(k, (0.0, 0.0))  # the robot rejects it, and it steps the rig
            continue
        if k % 50 == 7:
            statuses.append(server.control("status"))
        server._on_input(approach(server.state().q, k, target, expire=k % 50 == 25))
    counts = dict(server.rig.metrics.counts)
    statuses.append(server.control("reset", seed=4))
    for k in range(5):
        server._on_input(RobotCommand(seq=k, stamp_s=k * DT, deadline_s=1.0, dq=DOWN, sender="sim-client"))
    statuses.append(server.control("status"))
    return server.log, statuses, counts


def test_pipelined_steps_publish_exactly_what_the_serial_path_does() -> None:
    serial, piped = offline_run(pipeline=False, steps=290), offline_run(pipeline=True, steps=290)
    assert serial[2]["contact"] == 1 and serial[2]["puncture"] == 1, serial[2]  # the descent got there
    assert sum(key == "frame" for key, _ in serial[0]) == 149  # frames 0..145, frame 0 again after reset
    assert piped[0] == serial[0]  # every frame, truth record and state, byte for byte, in order
    assert piped[1] == serial[1]  # status reports the published state (counters, step, mode)
    by_step = {(st["step"], st["mode"]): st for st in serial[1]}
    assert by_step[(40, "estopped")]["rejected_commands"] == 0
    assert by_step[(130, "ok")]["rejected_commands"] == 9  # 3 intruder, 5 while e-stopped, 1 wrong length
    assert by_step[(107, "ok")]["ignored_commands"] == 4 and serial[1][-1]["step"] == 5


def test_each_step_publishes_truth_then_state_then_its_frame() -> None:
    """The state goes before the frame (and truth before both): a client that needs only the state (the
    MPC's preparation, a scripted client) has it while the frame is still on the wire, and the executive's
    frame → command interval starts at the frame's own arrival."""
    for pipeline in (False, True):
        log = offline_run(pipeline=pipeline, steps=40)[0]
        keys = [key for key, _ in log]
        frames = [i for i, key in enumerate(keys) if key == "frame"]
        assert len(frames) >= 20
        for i in frames:
            assert keys[i - 2:i] == ["truth", "state"], (pipeline, i, keys[i - 3:i + 1])
        assert keys[:3] == ["truth", "state", "frame"]  # step 0 too


def test_in_real_time_the_frame_goes_before_its_state() -> None:
    """A real-time executive ticks on each state and takes the latest frame: the step's frame must be
    there already, or perception would run one control step behind the camera."""
    server = OfflineServer(SimConfig(seed=3, realtime=True))
    server._open()
    server._publish(server.rig.initial(0.0))
    assert [key for key, _ in server.log] == ["frame", "truth", "state"]


def zenoh_run(pipeline: bool, monkeypatch: pytest.MonkeyPatch, steps: int) -> tuple[list[str], ...]:
    """The descent to puncture over Zenoh (an e-stop, a foreign and a stale command, expired deadlines on
    the way) against `python -m sim` with pipelining on or off: frame digests, truth, states, statuses."""
    monkeypatch.setenv("RVC_SIM_PIPELINE", "1" if pipeline else "0")
    sim = Sim("--seed", "3", keep_states=True)
    try:
        client = sim.client
        u, v = client.control("scene", n=1)["goal_candidates_px"][0]
        statuses = [json.dumps(client.control("status"), sort_keys=True)]
        state = client.states.latest()
        assert state is not None and state.seq == 0
        target: tuple[float, float] | None = None
        for k in range(steps):
            if k == 30:
                client.estop(True)
                assert client.states.wait_for(lambda s: s.mode == "estopped", 5.0) is not None
                statuses.append(json.dumps(client.control("status"), sort_keys=True))
            if k == 33:
                client.estop(False)
                assert client.states.wait_for(lambda s: s.mode == "stopped", 5.0) is not None
            if k == 50:  # one publisher: the device sees these before the owner's command for step 50
                client.commands.put(RobotCommand(seq=k, stamp_s=state.stamp_s, deadline_s=1.0,
                                                 dq=(0.0, 0.0, -5e-3, 0.0, 0.0), sender="intruder"))
                client.command(k - 1, state.stamp_s, DOWN)  # stale
            command = approach(state.q, k, target or (0.0, 0.0), expire=k % 50 == 25)
            state = client.step(command.dq, deadline_s=command.deadline_s)
            if target is None:
                nominal = wait_truth_step(client, 1)["nominal_tip_m"]
                target = ((u - 319.5) / 136.33e3 - nominal[0], (239.5 - v) / 136.33e3 - nominal[1])
        wait_truth_step(client, steps)
        assert wait_until(lambda: len(client.frame_digests) >= steps // 2 + 1, 5.0)
        statuses.append(json.dumps(client.control("status"), sort_keys=True))
        with client._lock:
            encoded = [encode(s).hex() for s in client.state_log]
        states = [s for i, s in enumerate(encoded) if i == 0 or s != encoded[i - 1]]  # idle repeats
        truths = [json.dumps(t, sort_keys=True) for t in sorted(client.truths, key=lambda t: t["step"])]
        return list(client.frame_digests), truths, states, statuses
    finally:
        assert sim.close() == 0


def test_pipelining_on_and_off_give_byte_identical_frames_truth_and_states(
        monkeypatch: pytest.MonkeyPatch) -> None:
    serial = zenoh_run(False, monkeypatch, steps=285)
    piped = zenoh_run(True, monkeypatch, steps=285)
    kinds = [e["type"] for t in serial[1] for e in json.loads(t)["events"]]
    assert kinds[:2] == ["contact", "puncture"], kinds
    assert len(serial[0]) == 285 // 2 + 1 and len(serial[1]) == 285
    assert any('"estopped"' in s for s in serial[3])
    for name, a, b in zip(("frames", "truth", "states", "statuses"), serial, piped, strict=True):
        assert a == b, name


def test_the_lockstep_client_never_drops_a_command_or_an_e_stop() -> None:
    """The simulator waits for each command: Zenoh's default congestion control drops a put that finds the
    transmit queue full for ~1 ms (a loaded machine), which stalled a lockstep run until its timeout."""
    import zenoh

    client = SimClient([loopback_endpoint()])
    try:
        for publisher in (client.commands, client.estops):
            assert publisher._pub.congestion_control == zenoh.CongestionControl.BLOCK, publisher.key
    finally:
        client.close()


# -- ownership and e-stop reset on the lockstep server ---------------------------------------------------


@pytest.mark.parametrize("pipeline", [False, True], ids=["serial", "pipelined"])
def test_a_quiet_owner_loses_a_lockstep_robot_after_half_a_second_of_wall_time(pipeline: bool) -> None:
    """`rvc-bt calibrate --connect` steps the simulator and leaves: its device time then stands still, and
    the next client (`rvc-bt run --connect`) must still get the robot once 0.5 s of wall time have passed."""
    server = OfflineServer(SimConfig(seed=3, render=False, pipeline=pipeline))
    server._open()
    server._start_serving()

    def send(sender: str) -> RobotState:
        seq = server.state().seq
        server._on_input(RobotCommand(seq=seq, stamp_s=0.0, deadline_s=1.0, dq=DOWN, sender=sender))
        return server.state()

    assert send("calibrate").seq == 1 and send("calibrate").seq == 2
    refused = send("executive")  # the owner was silent for less than 0.5 s
    assert refused.seq == 2 and server.rig.robot.foreign_commands == 1
    time.sleep(0.6)
    taken = send("executive")
    assert taken.seq == 3 and server.rig.robot.owner == "executive"
    assert send("calibrate").seq == 3  # the old owner is the foreign one now


@pytest.mark.parametrize("pipeline", [False, True], ids=["serial", "pipelined"])
def test_after_an_estop_reset_the_state_says_stopped(pipeline: bool) -> None:
    server = OfflineServer(SimConfig(seed=3, render=False, pipeline=pipeline))
    server._open()
    server._start_serving()
    for k in range(3):
        server._on_input(RobotCommand(seq=k, stamp_s=k * DT, deadline_s=1.0, dq=DOWN, sender="sim-client"))
    assert server.state().mode == "ok"
    server._on_input(EStop(engaged=True, source="test", stamp_s=0.0))
    assert server.state().mode == "estopped"
    server._on_input(EStop(engaged=False, source="test", stamp_s=0.0))
    assert server.state().mode == "stopped" and server.control("status")["mode"] == "stopped"


def test_frames_drawn_into_their_payloads_are_the_frames_drawn_alone() -> None:
    """The server's rig draws each frame into one of two payload buffers (`frame_payloads`): every payload
    decodes to the frame a plain rig draws for the same commands, and the frame before stays intact while
    the next is drawn (what the idle re-publish sends)."""
    from sim.clock import LockstepClock
    from sim.motion import EyeMotion
    from sim.server import SimRig

    for motion in (None, EyeMotion(60e-6, 0.3)):
        plain, drawn_in = SimRig(3, motion), SimRig(3, motion, frame_payloads=True)
        clocks = (LockstepClock(), LockstepClock())
        first = drawn_in.initial(0.0)
        assert first.frame_payload is not None and decode(bytes(first.frame_payload), Frame) == \
            plain.initial(0.0).frame
        previous: tuple[Frame, bytes] | None = None
        frames = 0
        for k in range(40):
            dq = (1e-3, -0.5e-3, -0.4e-3, 0.0, 0.0)  # moving: every frame is drawn anew
            outs = []
            for rig, clock in zip((plain, drawn_in), clocks, strict=True):
                rig.robot.submit(RobotCommand(seq=k, stamp_s=k * DT, deadline_s=(k + 3) * DT, dq=dq, sender="t"))
                now = clock.now_s()
                clock.advance()
                outs.append(rig.step(now, clock.now_s(), clock.frame_due()))
            want, got = outs
            assert got.truth == want.truth and got.state == want.state
            if want.frame is None:
                assert got.frame is None and got.frame_payload is None
                continue
            frames += 1
            assert got.frame_payload is not None and want.frame_payload is None
            assert decode(bytes(got.frame_payload), Frame) == want.frame == got.frame
            if previous is not None:  # drawing this frame left the previous one's buffer alone
                assert encode(previous[0]) == previous[1]
            previous = (got.frame, encode(want.frame))
        assert frames == 20


def test_the_server_puts_each_frame_from_its_payload() -> None:
    """No frame is encoded (copied) on the way out: the lockstep server puts the payload it drew into."""
    server = OfflineServer(SimConfig(seed=3))
    server._open()
    server._start_serving()
    for k in range(10):
        server._on_input(RobotCommand(seq=k, stamp_s=k * DT, deadline_s=1.0, dq=DOWN, sender="sim-client"))
    frames = [entry for entry in server.log if entry[0] == "frame"]
    recorder = server._pub_frame
    assert isinstance(recorder, _Recorder)
    assert len(frames) == 6 and recorder.raw_sizes == [256 + 640 * 480 * 3] * 6  # frames 0..5, all as drawn
