"""Log lines in recordings: every logger's lines reach `/rvc/log` while a recorder runs, whenever the logger
was made and on whichever thread it logs; nothing before or after the recording, nothing of another one.

The loggers under test are the project's own, made at import time (`rvc_bt.executive.runner._log`), which
is how every module logs: a capture that only reached loggers made after it would fail these tests.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import structlog

from rvc_bt.executive import runner
from rvc_bt.log import configure_logging, forward_to_taps, get_logger
from rvc_bt.recording import TrialRecorder, read_recording
from rvc_bt.recording.log_capture import LogCapture, format_line
from rvc_bt.transport.keys import Keys

# made when this module is imported, long before any recorder of these tests exists
_module_log = get_logger("tests.recording_logs")


def _logs(path: Path) -> list[dict[str, Any]]:
    recording = read_recording(path)
    assert recording.complete, recording.problem
    return recording.series("/rvc/log")


def _messages(path: Path) -> list[str]:
    return [line["message"] for line in _logs(path)]


def _recorder(path: Path) -> TrialRecorder:
    return TrialRecorder(path, None, Keys(), {"seed": 1})


@pytest.fixture(autouse=True)
def _no_bound_trial() -> Iterator[None]:
    """Lines here are compared as text: no trial id left bound (contextvars) by an earlier test."""
    structlog.contextvars.clear_contextvars()
    yield
    structlog.contextvars.clear_contextvars()


@pytest.fixture()
def structlog_config() -> Iterator[None]:
    """Put structlog's configuration back after a test that replaces it."""
    saved = structlog.get_config()
    try:
        yield
    finally:
        structlog.configure(**saved)


def test_a_logger_made_at_import_time_is_recorded_and_only_while_recording(tmp_path: Path) -> None:
    path = tmp_path / "t.mcap"
    runner._log.warning("before_recording")
    rec = _recorder(path)
    try:
        runner._log.warning("abort_policy_start", tick=7)
        _module_log.info("module_line")
    finally:
        rec.close()
    runner._log.warning("after_recording")
    lines = {line["message"]: line for line in _logs(path)}
    assert "abort_policy_start tick=7" in lines, f"recorded: {list(lines)}"
    assert lines["abort_policy_start tick=7"]["level"] == 3 and lines["abort_policy_start tick=7"]["name"] == \
        "executive"
    assert lines["module_line"]["level"] == 2 and lines["module_line"]["name"] == "tests.recording_logs"
    assert not any(m.startswith(("before_recording", "after_recording")) for m in lines)


def test_two_recordings_in_sequence_each_hold_only_their_own_lines(tmp_path: Path) -> None:
    first, second = tmp_path / "1.mcap", tmp_path / "2.mcap"
    with _recorder(first):
        runner._log.info("line_of_first")
    runner._log.info("line_between")
    with _recorder(second):
        runner._log.info("line_of_second")
    in_first, in_second = _messages(first), _messages(second)
    assert "line_of_first" in in_first and "line_of_second" not in in_first
    assert "line_of_second" in in_second and "line_of_first" not in in_second
    assert "line_between" not in in_first + in_second


def test_lines_logged_on_other_threads_are_all_recorded(tmp_path: Path) -> None:
    path = tmp_path / "threads.mcap"

    def worker(n: int) -> None:
        for i in range(50):
            runner._log.info("worker_line", worker=n, i=i)

    with _recorder(path):
        threads = [threading.Thread(target=worker, args=(n,)) for n in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=10.0)
    recorded = {m for m in _messages(path) if m.startswith("worker_line")}
    assert recorded == {f"worker_line worker={n} i={i}" for n in range(4) for i in range(50)}


def test_a_failing_sink_never_reaches_the_logging_call_and_is_counted() -> None:
    def broken(_level: int, _message: str, _name: str) -> None:
        raise OSError("disk gone")

    capture = LogCapture(broken)
    try:
        runner._log.info("still_fine")  # must not raise
        runner._log.error("still_fine_too")
    finally:
        capture.detach()
    assert capture.failed == 2 and "disk gone" in capture.last_error and capture.captured == 0
    runner._log.info("after_detach")
    assert capture.failed == 2


def test_a_detached_capture_gets_nothing_and_detach_is_idempotent() -> None:
    got: list[str] = []
    capture = LogCapture(lambda _level, message, _name: got.append(message))
    runner._log.info("while_attached")
    capture.detach()
    capture.detach()
    runner._log.info("after_detach")
    assert got == ["while_attached"] and not capture.active


def test_two_captures_at_once_both_get_the_line() -> None:
    a: list[str] = []
    b: list[str] = []
    first = LogCapture(lambda _level, message, _name: a.append(message))
    second = LogCapture(lambda _level, message, _name: b.append(message))
    try:
        runner._log.info("shared_line")
    finally:
        first.detach()
        runner._log.info("second_only")
        second.detach()
    assert a == ["shared_line"] and b == ["shared_line", "second_only"]


def test_a_capture_still_sees_loggers_after_structlog_was_reconfigured_by_hand(structlog_config: None) -> None:
    structlog.configure(processors=[structlog.processors.JSONRenderer()])  # a library user's own setup
    made_after = get_logger("tests.reconfigured")
    got: list[str] = []
    capture = LogCapture(lambda _level, message, _name: got.append(message))
    try:
        get_logger("tests.reconfigured_later").info("later_line")
        made_after.info("after_line")
        runner._log.info("import_time_line")
    finally:
        capture.detach()
    # Loggers are lazy proxies: whenever one was made, it logs through the configuration of the moment,
    # which the capture put the tap back into.
    assert got == ["later_line", "after_line", "import_time_line"]


def test_the_tap_leaves_the_line_as_the_renderer_gets_it(structlog_config: None) -> None:
    configure_logging("json")
    chain = structlog.get_config()["processors"]
    # the taps, then the terminal's level filter (recordings keep info lines below it), then the renderer
    assert chain[-3] is forward_to_taps and isinstance(chain[-1], structlog.processors.JSONRenderer)
    event = {"event": "x", "level": "info", "component": "c", "n": 1}
    capture = LogCapture(lambda *_: None)
    try:
        out = forward_to_taps(None, "info", event)
    finally:
        capture.detach()
    assert out is event and event == {"event": "x", "level": "info", "component": "c", "n": 1}


@pytest.mark.parametrize(("method", "event", "expected"), [
    ("info", {"event": "run_finished", "status": "done", "timestamp": "t", "level": "info",
              "component": "executive"}, (2, "run_finished status=done", "executive")),
    ("warning", {"event": "robot_stop"}, (3, "robot_stop", "")),
    ("error", {"event": "run_error", "exception": "Traceback"}, (4, "run_error exception=Traceback", "")),
    ("critical", {"event": "x"}, (5, "x", "")),
], ids=["info-with-fields", "warning", "error-with-traceback", "critical"])
def test_format_line(method: str, event: dict[str, Any], expected: tuple[int, str, str]) -> None:
    assert format_line(method, event) == expected


def test_the_cli_s_log_flags_apply_to_loggers_made_at_import_time(structlog_config: None,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    """`runner._log` exists before the CLI parses --log-format/--log-level; it still follows them."""
    configure_logging("console", "warning")
    runner._log.info("below_the_level")
    runner._log.warning("at_the_level")
    err = capsys.readouterr().err
    assert "below_the_level" not in err
    assert "at_the_level" in err and not err.lstrip().startswith("{")  # console lines, not JSON
    configure_logging("json", "info")
    runner._log.info("json_now")
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert json.loads(line)["event"] == "json_now"


def test_a_recording_keeps_info_lines_when_the_terminal_shows_warnings_only(
        structlog_config: None, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`--log-level warning` (and the bench's trial workers) quiets the terminal, not the recording: the
    trial's info lines (goal, contact, puncture ...) are what a researcher replays."""
    configure_logging("json", "warning")
    path = tmp_path / "quiet.mcap"
    rec = _recorder(path)
    try:
        runner._log.info("info_line", tick=3)
        runner._log.debug("debug_line")
        runner._log.warning("warning_line")
    finally:
        rec.close()
    err = capsys.readouterr().err
    assert "info_line" not in err and "debug_line" not in err and "warning_line" in err
    messages = _messages(path)
    assert "info_line tick=3" in messages and "warning_line" in messages
    assert not any(m.startswith("debug_line") for m in messages)  # below info: neither printed nor recorded


def test_debug_lines_reach_the_recording_when_the_terminal_shows_them(
        structlog_config: None, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    configure_logging("json", "debug")
    path = tmp_path / "verbose.mcap"
    rec = _recorder(path)
    try:
        runner._log.debug("debug_line")
    finally:
        rec.close()
    assert "debug_line" in capsys.readouterr().err
    assert "debug_line" in _messages(path)
