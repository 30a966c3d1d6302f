"""What `rvc-bt run` shows a user: the printed summary in words, and `--keep-console`, which keeps the web
console up after the trial so its outcome can be seen (and exits with the trial's code on Ctrl-C)."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import pytest

from rvc_bt.commands import run as run_command

ROOT = Path(__file__).resolve().parents[1]


def _summary(**changes: object) -> dict[str, object]:
    base: dict[str, object] = {
        "outcome": "failure", "reason": "navigate_safely: robot e-stopped", "goal_px": None, "xy_error_um": None,
        "contact_overshoot_um": None, "puncture_overshoot_um": None, "duration_s": 0.0, "wall_s": 0.3,
        "rcm_error_max_um": None, "double_puncture": None, "tissue_damage": None, "recording": None}
    return {**base, **changes}


def test_the_printed_summary_has_no_python_none(capsys: pytest.CaptureFixture[str]) -> None:
    run_command._print(_summary())
    out = capsys.readouterr().out
    assert "None" not in out
    assert "goal —" in out and "double puncture —" in out and "tissue damage —" in out


def test_the_printed_summary_says_yes_and_no_and_the_goal_in_pixels(capsys: pytest.CaptureFixture[str]) -> None:
    run_command._print(_summary(goal_px=[259.0, 85.0], double_puncture=False, tissue_damage=True))
    out = capsys.readouterr().out
    assert "goal (259.0, 85.0) px" in out and "double puncture no" in out and "tissue damage yes" in out
    assert "False" not in out and "True" not in out


def test_keep_console_without_console_is_a_usage_error() -> None:
    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "run", "trees/navigate_only.yaml", "--keep-console",
                           "--no-record"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "--keep-console" in proc.stderr and "--console" in proc.stderr


def _lines(proc: subprocess.Popen[str], into: list[str]) -> None:
    assert proc.stdout is not None
    for line in proc.stdout:
        into.append(line)


def _wait_for(lines: list[str], pattern: str, timeout_s: float) -> re.Match[str] | None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for line in list(lines):
            if (m := re.search(pattern, line)) is not None:
                return m
        time.sleep(0.1)
    return None


def test_keep_console_serves_after_the_trial_and_exits_with_its_code_on_sigint() -> None:
    proc = subprocess.Popen([sys.executable, "-m", "rvc_bt.cli", "run", "trees/cannulation.yaml", "--seed", "2",
                             "--no-record", "--console", "0", "--keep-console"], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    lines: list[str] = []
    reader = threading.Thread(target=_lines, args=(proc, lines), daemon=True)
    reader.start()
    try:
        kept = _wait_for(lines, r"console: (http://127\.0\.0\.1:\d+/) \(kept open after the trial; Ctrl-C to exit\)",
                         180.0)
        assert kept is not None, "".join(lines)
        outcome = next(line for line in lines if line.startswith(("SUCCESS", "FAILURE")))
        time.sleep(0.5)  # the trial is over: nothing answers on the bus any more (a whole cannulation:
        # long enough for the console to have attached to it on a loaded machine)
        with urllib.request.urlopen(kept.group(1) + "api/status", timeout=5) as res:
            assert res.status == 200
            status = json.loads(res.read())
        assert status["snapshot"] is not None and status["frame"] is not None  # the trial's last tree and frame
        assert proc.poll() is None
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=30)
    finally:
        if proc.poll() is None:  # the reader thread owns stdout: no communicate() here
            proc.kill()
            proc.wait(timeout=10)
    assert code == (0 if outcome.startswith("SUCCESS") else 1)
