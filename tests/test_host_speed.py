"""The host reference `bench sim` prints beside its factor: both workloads timed, in the units it states."""

from __future__ import annotations

from rvc_bt.bench.host_speed import OPENCV_PASSES, PYTHON_LOOP_ITERATIONS, host_reference


def test_host_reference_times_a_python_loop_and_a_full_frame_opencv_pass() -> None:
    reference = host_reference()
    assert reference["python_loop_iterations"] == PYTHON_LOOP_ITERATIONS
    assert reference["frame_shape"] == [480, 640, 3]
    # 200k loop iterations take milliseconds on any host this runs on, never nothing and never seconds.
    assert 0.5 < reference["python_loop_ms"] < 2000.0
    # One weighted sum over 921,600 bytes (averaged over OPENCV_PASSES passes): microseconds to milliseconds.
    assert OPENCV_PASSES >= 10 and 0.001 < reference["opencv_frame_pass_ms"] < 200.0
