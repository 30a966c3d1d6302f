"""End to end: `rvc-bt run` starts the simulator as a child process and drives it in lockstep over Zenoh;
`rvc-bt watch` in another process shows the live tree from the snapshots."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from zenoh_util import free_port

ROOT = Path(__file__).resolve().parents[1]


def _rvc(*args: str) -> list[str]:
    return [sys.executable, "-m", "rvc_bt.cli", "--log-format", "json", "--log-level", "warning", *args]


def test_navigation_tree_runs_end_to_end_in_lockstep(tmp_path: Path) -> None:
    out = tmp_path / "run.json"
    proc = subprocess.run(_rvc("run", str(ROOT / "trees/navigate_only.yaml"), "--seed", "21", "--json", str(out)),
                          capture_output=True, text=True, timeout=240, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads(out.read_text())
    assert summary["outcome"] == "success"
    assert summary["xy_error_um"] is not None and summary["xy_error_um"] <= 15.0
    assert summary["rcm_error_max_um"] <= 10.0
    assert summary["tissue_damage"] is False and summary["double_puncture"] is False
    assert 0 < summary["duration_s"] <= 20.0
    assert summary["weights"] is None  # this tree runs no puncture detector


def test_navigation_starts_when_the_defocused_tip_is_invisible_at_home(tmp_path: Path) -> None:
    # Seed 30126: at home (1.5 mm) the faint, defocused needle over a vein junction is not found at all;
    # navigation once failed after 10 frames. It descends to its height by kinematics and finds it there.
    out = tmp_path / "run.json"
    proc = subprocess.run(_rvc("run", str(ROOT / "trees/navigate_only.yaml"), "--seed", "30126", "--no-record",
                               "--json", str(out)), capture_output=True, text=True, timeout=240, cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads(out.read_text())
    assert summary["outcome"] == "success" and summary["xy_error_um"] <= 15.0


def test_watch_shows_the_live_tree_of_a_running_trial(tmp_path: Path) -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    # The run waits for a console goal, so it is still running whenever `watch` gets there: a trial that
    # chose its own goal could end (~3 s) before `watch` had started on a loaded machine.
    run = subprocess.Popen(_rvc("run", str(ROOT / "trees/navigate_only.yaml"), "--seed", "22", "--listen", endpoint,
                                "--goal", "console"),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        watch = subprocess.run(_rvc("watch", "--connect", endpoint, "--once", "--plain", "--timeout", "120"),
                               capture_output=True, text=True, timeout=180, cwd=ROOT)
        assert watch.returncode == 0, watch.stderr
        text = watch.stdout
        assert "navigate_only" in text
        assert "navigate_safely [Guard]" in text
        assert "navigate [Navigate]" in text
    finally:
        run.send_signal(signal.SIGINT)  # waiting for a goal: stop it (halt, abort policy, exit 1)
        try:
            run.wait(timeout=120)
        except subprocess.TimeoutExpired:
            run.kill()
            run.wait()


@pytest.mark.parametrize(("args", "words"), [
    (["--goal", "2000,10"], "off the 640x480 image"),
    (["--goal", "abc"], "expected X,Y"),
    (["--set", "navigate.speed_mm_s=99"], "speed_mm_s"),
    (["--set", "navigat.speed_mm_s=1"], "did you mean"),
], ids=["goal-off-image", "goal-malformed", "param-out-of-range", "unknown-node"])
def test_bad_input_is_refused_before_anything_moves(args: list[str], words: str) -> None:
    proc = subprocess.run(_rvc("run", str(ROOT / "trees/navigate_only.yaml"), "--seed", "1", *args),
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert words in proc.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_halts_the_trial_and_exits_non_zero(tmp_path: Path, sig: int) -> None:
    out = tmp_path / "run.json"
    cmd = _rvc("run", str(ROOT / "tests/run_trees/navigate_then_hold.yaml"), "--seed", "23", "--json", str(out))
    cmd[cmd.index("warning")] = "info"
    run = subprocess.Popen(cmd,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and "goal_chosen" not in (line := run.stderr.readline()):
            assert line or run.poll() is None, "run ended before it started moving"
        time.sleep(1.0)
        run.send_signal(sig)
        stdout, _ = run.communicate(timeout=60)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
    assert run.returncode == 1
    assert "interrupted" in stdout
    summary = json.loads(out.read_text())
    assert summary["status"] == "interrupted" and summary["outcome"] == "failure"


def test_ctrl_c_in_a_terminal_reaches_only_the_executive_so_the_abort_policy_can_retract(tmp_path: Path) -> None:
    """A terminal's Ctrl-C signals the whole foreground process group. The embedded simulator runs in its
    own session, so it outlives the signal: the robot gets its zero and the abort policy completes."""
    out = tmp_path / "run.json"
    cmd = _rvc("run", str(ROOT / "tests/run_trees/navigate_hold_abort.yaml"), "--seed", "23", "--json", str(out),
               "--no-record")
    cmd[cmd.index("warning")] = "info"
    run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                           start_new_session=True)  # the group a terminal would signal: the run and its children
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and "goal_chosen" not in (line := run.stderr.readline()):
            assert line or run.poll() is None, "run ended before it started moving"
        time.sleep(1.0)
        os.killpg(run.pid, signal.SIGINT)
        run.communicate(timeout=90)
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGKILL)
            run.wait()
    summary = json.loads(out.read_text())
    assert summary["status"] == "interrupted", summary
    # completed by the retract itself: no fault and no fallback to the hold (the retract needs no insertion)
    assert summary["reason"].endswith("abort policy: completed"), summary["reason"]


def test_a_failed_tree_runs_its_abort_policy(tmp_path: Path) -> None:
    out = tmp_path / "run.json"
    proc = subprocess.run(_rvc("run", str(ROOT / "tests/run_trees/fail_then_abort.yaml"), "--seed", "24",
                               "--json", str(out)), capture_output=True, text=True, timeout=240, cwd=ROOT)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    summary = json.loads(out.read_text())
    assert summary["status"] == "failure"
    assert "not aligned within 0.5 s" in summary["reason"]
    assert summary["reason"].endswith("abort policy: completed"), summary["reason"]  # the retract, no fallback
    assert "skill_fault" not in proc.stderr


def test_grazing_contact_does_not_crash_the_simulator(tmp_path: Path) -> None:
    """Regression: on eye 347 a grazing contact bounced between free and contact until RecursionError."""
    out = tmp_path / "run.json"
    proc = subprocess.run(_rvc("run", str(ROOT / "trees/cannulation.yaml"), "--seed", "347", "--no-record",
                               "--json", str(out)), capture_output=True, text=True, timeout=240, cwd=ROOT)
    summary = json.loads(out.read_text())
    assert summary["status"] != "device_lost", summary["reason"]
    assert summary["weights"].endswith("weights/puncture.pt")  # the shipped ones, named in the summary
    assert proc.returncode in (0, 1)


@pytest.mark.parametrize(("flag", "words"), [
    ("--goal", ["--goal ", "not on a vein in the first frame", "click on a vein"]),
    ("--set", ["node 'goal': goal_px ", "not on a vein in the first frame", "set goal_px on a vein"]),
], ids=["command-line", "tree-parameter"])
def test_a_goal_off_every_vein_is_refused_before_anything_moves(flag: str, words: list[str]) -> None:
    import cv2
    import numpy as np

    from rvc_bt.executive.goal_picker import vessel_mask
    from sim.render import MicroscopeRenderer, NeedleRenderState
    from sim.robot_description import NeedleRobotSpec
    from sim.scene import make_scene

    holder, elbow, tip = NeedleRobotSpec().home_points_m()
    image = MicroscopeRenderer(make_scene(1)).render(NeedleRenderState(holder, elbow, tip), 0)
    far = cv2.distanceTransform(255 - vessel_mask(image), cv2.DIST_L2, 5)[100:380, 380:600]
    v, u = np.unravel_index(int(np.argmax(far)), far.shape)
    assert far[v, u] > 15  # a point well away from every vein of this eye
    goal = ["--goal", f"{u + 380},{v + 100}"] if flag == "--goal" else ["--set", f"goal.goal_px=[{u + 380},{v + 100}]"]
    proc = subprocess.run(_rvc("run", str(ROOT / "trees/navigate_only.yaml"), "--seed", "1", "--no-record", *goal),
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert all(word in proc.stderr for word in words), proc.stderr
    assert "goal_chosen" not in proc.stderr  # nothing picked another goal meanwhile


def test_a_trial_waiting_for_a_goal_says_how_to_give_one() -> None:
    proc = subprocess.run(_rvc("run", str(ROOT / "trees/navigate_only.yaml"), "--goal", "console", "--max-duration",
                               "1", "--set", "goal.timeout_s=3", "--no-record"),
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    # the wait is not procedure time (--max-duration 1 does not end it); WaitForGoal's wall-clock timeout does
    assert "goal: no goal within 3 s" in proc.stdout + proc.stderr
    [line] = [json.loads(x) for x in proc.stderr.splitlines() if '"waiting_for_goal"' in x]
    assert "rvc-bt console" in line["hint"] and "--goal U,V" in line["hint"] and line["key"] == "rvc/ui/goal"
