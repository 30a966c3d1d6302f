"""`rvc-bt run --connect` against a simulator that is already running: a second trial finds the device idle
at any lockstep step (an odd one has no frame at its own stamp) and starts from the newest frame; each
executive process commands under a name of its own, so a second one is refused by the device's ownership
instead of driving the robot too. Real simulator process, real Zenoh."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from rvc_bt.bench.sim_bench import SimClient
from rvc_bt.devices.embedded_sim import free_loopback_endpoint, start_simulator, stop_simulator
from rvc_bt.executive.device_link import _why_silent
from rvc_bt.executive.robot_link import executive_sender
from rvc_bt.executive.session import TrialOptions, run_trial
from rvc_bt.transport.codec import RobotCommand, RobotState
from rvc_bt.transport.session import TransportConfig
from rvc_bt.tree.load import load_tree

ROOT = Path(__file__).resolve().parents[1]
SEED = 3


@pytest.fixture
def simulator() -> Iterator[str]:
    endpoint = free_loopback_endpoint()
    proc = start_simulator(["--seed", str(SEED), "--listen", endpoint])
    try:
        yield endpoint
    finally:
        stop_simulator(proc)


def test_a_trial_starts_on_a_simulator_idling_at_an_odd_step(simulator: str) -> None:
    client = SimClient([simulator], digest_frames=False)
    try:
        client.wait_ready()
        client.wait_frame_seq(0, timeout_s=10.0)
        state = client.step([0.0] * 5)  # another client's single step: the device now idles at step 1
        goal = client.control("scene", n=1)["goal_candidates_px"][0]
    finally:
        client.close()
    assert state.seq == 1
    options = TrialOptions(tree=load_tree(ROOT / "trees/navigate_only.yaml"), seed=SEED,
                           goal_px=(float(goal[0]), float(goal[1])),
                           transport=TransportConfig(connect=(simulator,)), max_duration_s=30.0)
    result = run_trial(options)
    assert result.outcome.status == "success", result.outcome.reason


def test_each_executive_process_commands_under_its_own_name() -> None:
    code = "from rvc_bt.executive.robot_link import executive_sender; print(executive_sender())"
    others = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                             timeout=60).stdout.strip() for _ in range(2)}
    names = others | {executive_sender()}
    assert len(names) == 3, names  # the device owns the robot by this name: two executives must differ
    assert all(name.startswith("executive@") for name in names)


def _state(seq: int, rejected: int) -> RobotState:
    return RobotState(seq=seq, stamp_s=seq / 60.0, q=(0.0,) * 5, dq=(0.0,) * 5, mode="ok", rejected_commands=rejected)


def test_a_silent_robot_is_explained_by_its_last_states() -> None:
    assert _why_silent(_state(7, 0), _state(7, 3), 7).startswith("the robot refused 3 of our commands meanwhile: "
                                                                  "another sender may own it")
    assert _why_silent(_state(537, 0), _state(0, 0), 537) == ("the device restarted: its state seq went back to 0; "
                                                              "start the trial again")
    assert _why_silent(_state(7, 2), _state(7, 2), 7) == "is the robot device running?"
    assert _why_silent(None, None, 7) == "is the robot device running?"


def test_an_idle_lockstep_simulator_repeats_its_state_with_the_commands_it_refused(simulator: str) -> None:
    """The idle repeat is rebuilt, so a sender whose commands the device refuses without stepping (another
    owns it, or, as here, a stale seq: no wall-clock timing involved) sees the count grow, and `_why_silent`
    can say so."""
    client = SimClient([simulator], digest_frames=False)
    try:
        client.wait_ready()
        start = client.step([0.0] * 5)
        client.commands.put(RobotCommand(seq=start.seq - 1, stamp_s=start.stamp_s, deadline_s=start.stamp_s + 0.05,
                                         dq=(0.0,) * 5, sender="sim-client"))
        repeat = client.states.wait_for(
            lambda s: s.seq == start.seq and s.rejected_commands > start.rejected_commands, 5.0)
    finally:
        client.close()
    assert repeat is not None, "the idle repeats never showed the refused command"


def test_an_executive_started_before_its_simulator_waits_for_it(tmp_path: Path) -> None:
    """Start order is the user's: the run waits for the devices (and says so) instead of failing at 10 s,
    which Zenoh's reconnect back-off could reach even with the simulator up after 5 s."""
    endpoint = free_loopback_endpoint()
    out = tmp_path / "late.json"
    run = subprocess.Popen([sys.executable, "-m", "rvc_bt.cli", "--log-format", "json", "run",
                            str(ROOT / "trees/navigate_only.yaml"), "--connect", endpoint, "--goal", "console",
                            "--set", "goal.timeout_s=5", "--no-record", "--json", str(out)],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    time.sleep(6.0)
    proc = start_simulator(["--seed", str(SEED), "--listen", endpoint])
    try:
        _, err = run.communicate(timeout=120)
    finally:
        stop_simulator(proc)
    assert '"waiting_for_devices"' in err
    # it reached the device and ran the tree: the goal wait (nobody clicks) is what ends it
    assert json.loads(out.read_text())["reason"].startswith("goal: no goal within 5 s"), err[-2000:]
