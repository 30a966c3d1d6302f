"""The host reference `bench sim` prints beside its factor: both workloads timed, in the units it states, and
the machine's busy cores and hypervisor steal from /proc/stat."""

from __future__ import annotations

import time

from rvc_bt.bench.host_speed import OPENCV_PASSES, PYTHON_LOOP_ITERATIONS, HostTicks, host_reference, host_shares
from rvc_bt.bench.sim_bench import shared_machine_notes


def test_host_reference_times_a_python_loop_and_a_full_frame_opencv_pass() -> None:
    reference = host_reference()
    assert reference["python_loop_iterations"] == PYTHON_LOOP_ITERATIONS
    assert reference["frame_shape"] == [480, 640, 3]
    # 200k loop iterations take milliseconds on any host this runs on, never nothing and never seconds.
    assert 0.5 < reference["python_loop_ms"] < 2000.0
    # One weighted sum over 921,600 bytes (averaged over OPENCV_PASSES passes): microseconds to milliseconds.
    assert OPENCV_PASSES >= 10 and 0.001 < reference["opencv_frame_pass_ms"] < 200.0


def test_host_ticks_count_a_busy_loop_as_busy_cores() -> None:
    before = HostTicks.read()
    start = time.perf_counter()
    while time.perf_counter() - start < 0.3:  # one core busy for 0.3 s
        pass
    after = HostTicks.read()
    wall = time.perf_counter() - start
    assert before is not None and after is not None  # the suite runs on Linux
    shares = host_shares(before, after, 100.0, wall)
    assert shares["busy_cores"] is not None and shares["busy_cores"] >= 0.6  # this loop, at least
    assert shares["steal_share"] is not None and 0.0 <= shares["steal_share"] <= 1.0


def test_host_shares_from_known_ticks_and_without_readings() -> None:
    before = HostTicks(total=1000, idle=600, steal=10)
    after = HostTicks(total=1400, idle=700, steal=50)  # 400 ticks: 100 idle, 40 stolen, 260 busy
    shares = host_shares(before, after, 100.0, 2.0)
    assert shares["steal_share"] == 40 / 400
    assert shares["busy_cores"] == 260 / 100.0 / 2.0
    assert host_shares(None, after, 100.0, 2.0) == {"steal_share": None, "busy_cores": None}
    assert host_shares(after, after, 100.0, 2.0) == {"steal_share": None, "busy_cores": None}


def test_a_shared_machine_is_named_only_above_the_thresholds() -> None:
    assert shared_machine_notes(0.1, 0.01) == []
    assert shared_machine_notes(None, None) == []
    [others] = shared_machine_notes(0.86, 0.0)
    assert "other processes kept 0.86 of a core busy" in others
    assert shared_machine_notes(0.0, 0.0, (19.0, 20.5)) == []  # within 20 %
    [drift] = shared_machine_notes(0.0, 0.0, (21.7, 32.0))  # measured on 2026-12-17, nothing else running
    assert "21.7 ms before the runs and 32.0 ms after" in drift
    [steal] = shared_machine_notes(0.0, 0.12)
    assert "hypervisor took 12 %" in steal


def test_a_second_busy_simulator_thread_is_named() -> None:
    lockstep = {"tid": 11, "name": "python", "cpu_share": 0.86}
    # measured on 2026-12-17 before OpenCV ran on one thread: its pool's worker at half a core
    spinner = {"tid": 7, "name": "python", "cpu_share": 0.53}
    [note] = shared_machine_notes(0.0, 0.0, None, [lockstep, spinner])
    assert "a second simulator thread (python 7) kept 0.53 of a core busy" in note
    assert shared_machine_notes(0.0, 0.0, None, [lockstep, {**spinner, "cpu_share": 0.05}]) == []
    assert shared_machine_notes(0.0, 0.0, None, [lockstep]) == []
    assert shared_machine_notes(0.0, 0.0, None, None) == []
