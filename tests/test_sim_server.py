"""The simulator device process over real Zenoh: `python -m sim` as a child, a test session connected."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time
from collections.abc import Iterator

import numpy as np
import pytest
from zenoh_util import loopback_endpoint, wait_until

from rvc_bt.bench.sim_bench import SimClient, bench_sim, start_simulator, stop_simulator
from rvc_bt.model.description import RobotDescription
from rvc_bt.transport.bus import query
from rvc_bt.transport.codec import CameraInfo, JsonMessage, RobotCommand, encode

DT = 1.0 / 60.0
DOWN = (0.0, 0.0, -1e-3, 0.0, 0.0)
STILL = (0.0,) * 5


class Sim:
    """A running simulator child and a connected client; `close` stops both and returns the exit code."""

    def __init__(self, *args: str) -> None:
        self.endpoint = loopback_endpoint()
        self.proc = start_simulator(["--listen", self.endpoint, *args])
        try:
            self.client = SimClient([self.endpoint])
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
        seq, deadline = 0, 0.0
        for _ in range(30):
            stamp = time.time()
            deadline = stamp + 0.05
            client.command(seq, stamp, DOWN, deadline_s=deadline)
            seq += 1
            time.sleep(DT)
        moving = client.states.latest()
        assert moving is not None and moving.dq[2] < 0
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
def test_bench_sim_reports_realtime_factor() -> None:
    result = bench_sim(seed=0, duration_s=1.0)
    assert result["steps"] == 60 and result["frames"] >= 29
    assert result["realtime_factor"] > 0 and result["frames_per_s"] > 0
