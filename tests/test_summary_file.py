"""Summary files: strict JSON (NaN/inf as null), written whole or not at all, and a write that fails after the
work names the path and still hands the summary over on stderr (nothing measured is lost)."""

from __future__ import annotations

import errno
import json
import math
import os
import stat
import threading
from pathlib import Path
from typing import Any

import pytest

from rvc_bt.cli import main
from rvc_bt.summary_file import SummaryWriteError, strict_json, write_summary


def _disk_full(*_args: Any, **_kwargs: Any) -> None:
    raise OSError(errno.ENOSPC, "No space left on device")


def test_non_finite_numbers_become_null_at_every_depth() -> None:
    doc = {"a": math.nan, "b": [1.0, math.inf, {"c": -math.inf, "d": (2, math.nan)}], "e": "nan", "f": 3}
    assert strict_json(doc) == {"a": None, "b": [1.0, None, {"c": None, "d": [2, None]}], "e": "nan", "f": 3}


def test_a_summary_is_written_with_its_folders_and_the_usual_mode(tmp_path: Path) -> None:
    path = tmp_path / "deep" / "er" / "s.json"
    write_summary("--json", path, {"median": math.nan, "runs": [1.5, 2.5]})
    assert json.loads(path.read_text()) == {"median": None, "runs": [1.5, 2.5]}  # strict: no NaN token
    mask = os.umask(0o022)
    os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask
    assert [p.name for p in path.parent.iterdir()] == ["s.json"]  # no temporary file left beside it


def test_a_failed_write_keeps_the_old_file_whole_and_prints_the_summary(tmp_path: Path,
                                                                       monkeypatch: pytest.MonkeyPatch,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "s.json"
    path.write_text('{"old": true}\n')
    monkeypatch.setattr("rvc_bt.summary_file.os.replace", _disk_full)
    with pytest.raises(SummaryWriteError, match=r"--json .*s\.json: could not write the summary \(No space left"):
        write_summary("--json", path, {"new": 1})
    assert path.read_text() == '{"old": true}\n'
    assert [p.name for p in tmp_path.iterdir()] == ["s.json"]
    assert json.loads(capsys.readouterr().err) == {"new": 1}


def test_a_path_under_a_file_fails_with_the_path_named(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    with pytest.raises(SummaryWriteError, match=r"--out .*a_file/summary\.json: could not write"):
        write_summary("--out", a_file / "summary.json", {"k": [1, 2]})
    assert json.loads(capsys.readouterr().err) == {"k": [1, 2]}


def test_a_fifo_is_written_directly_and_nothing_is_left_beside_it(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    received: list[str] = []
    reader = threading.Thread(target=lambda: received.append(fifo.read_text()), daemon=True)
    reader.start()
    write_summary("--json", fifo, {"k": 1, "x": math.nan})  # a rename onto a FIFO would replace it by a file
    reader.join(timeout=10)
    assert json.loads(received[0]) == {"k": 1, "x": None}
    assert [p.name for p in tmp_path.iterdir()] == ["pipe"] and fifo.is_fifo()


def test_the_cli_reports_a_failed_summary_write_after_the_bench_without_a_traceback(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "mpc.json"
    monkeypatch.setattr("rvc_bt.summary_file.os.replace", _disk_full)  # the early path check still passes
    code = main(["bench", "mpc", "--procedures", "1", "--horizon", "3", "--json", str(path)])
    out, err = capsys.readouterr()
    assert code == 1
    assert "MPC: horizon 3" in out  # the bench ran and printed its result
    assert f"rvc-bt bench: --json {path}: could not write the summary (No space left on device)" in err
    assert "Traceback" not in err
    printed = json.loads(err[:err.index("rvc-bt bench:")])
    assert printed["horizon"] == 3 and printed["solves"] > 0
    assert not path.exists()
