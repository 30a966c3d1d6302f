"""Output paths (--record, --json, --out) that cannot be written are refused (exit 2, flag and path named)
before a trial, a bench or a report starts, so no result is lost after the work; good paths still work."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from rvc_bt.cli import main
from rvc_bt.commands._arg_checks import writable_file, writable_folder
from rvc_bt.errors import UsageError
from rvc_bt.recording.writer import TrialRecorder
from rvc_bt.transport.keys import Keys

ROOT = Path(__file__).resolve().parents[1]
TREE = str(ROOT / "trees/navigate_only.yaml")
FAST_S = 1.0
NO_PROC = Path("/proc/nope")  # under /proc nothing can be created, not even by root


def _layout(tmp_path: Path) -> dict[str, Path]:
    folder = tmp_path / "a_folder"
    folder.mkdir()
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    return {"folder": folder, "file": a_file, "under_file": a_file / "x.json", "proc": NO_PROC / "x.mcap"}


@pytest.mark.parametrize(("argv", "flag", "where", "words"), [
    (["run", TREE, "--record", "{}"], "--record", "folder", "is a folder"),
    (["run", TREE, "--record", "{}"], "--record", "proc", "cannot create files in /proc"),
    (["run", TREE, "--no-record", "--json", "{}"], "--json", "folder", "is a folder"),
    (["run", TREE, "--no-record", "--json", "{}"], "--json", "under_file", "is not a folder"),
    (["bench", "mpc", "--json", "{}"], "--json", "folder", "is a folder"),
    (["bench", "mpc", "--json", "{}"], "--json", "proc", "cannot create files in /proc"),
    (["bench", "trials", "--trials", "1", "--out", "{}"], "--out", "file", "is not a folder"),
    (["eval", "tip", "--runs", "1", "--json", "{}"], "--json", "folder", "is a folder"),
    (["report", "{recording}", "--out", "{}"], "--out", "file", "is not a folder"),
], ids=["run-record-folder", "run-record-proc", "run-json-folder", "run-json-under-file", "bench-json-folder",
        "bench-json-proc", "bench-trials-out-file", "eval-json-folder", "report-out-file"])
def test_an_unwritable_output_is_refused_before_the_work(argv: list[str], flag: str, where: str, words: str,
                                                         tmp_path: Path, nothing_starts: list[str],
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    paths = _layout(tmp_path)
    recording = tmp_path / "trial.mcap"
    recording.write_bytes(b"")  # only has to exist: the --out check comes before it is read
    bad = paths[where]
    argv = [a.replace("{recording}", str(recording)).replace("{}", str(bad)) for a in argv]
    began = time.perf_counter()
    code = main(argv)
    elapsed = time.perf_counter() - began
    err = capsys.readouterr().err
    assert code == 2, err
    assert f"{flag} {bad}" in err and words in err, err
    assert "Traceback" not in err
    assert elapsed < FAST_S and nothing_starts == []


def test_the_checks_create_nothing_and_accept_new_nested_paths(tmp_path: Path) -> None:
    nested = tmp_path / "new" / "deeper" / "summary.json"
    assert writable_file("--json", nested) == nested
    assert writable_folder("--out", tmp_path / "out" / "figs") == tmp_path / "out" / "figs"
    assert sorted(tmp_path.iterdir()) == []  # no folder made and no probe file left behind
    existing = tmp_path / "old.json"
    existing.write_text("{}")
    assert writable_file("--json", existing) == existing and existing.read_text() == "{}"


def test_a_good_json_path_is_still_written_with_its_folders(tmp_path: Path) -> None:
    out = tmp_path / "new" / "mpc.json"
    assert main(["bench", "mpc", "--procedures", "1", "--horizon", "3", "--json", str(out)]) == 0
    summary = json.loads(out.read_text())
    assert summary["horizon"] == 3 and summary["solves"] > 0


def test_the_recorder_names_a_path_it_cannot_write(tmp_path: Path) -> None:
    """Callers other than the commands (bench workers, scripts) get a UsageError too, not an OSError."""
    with pytest.raises(UsageError) as e:
        TrialRecorder(tmp_path, None, Keys("rvc"), {"tree": "t"})
    assert str(tmp_path) in str(e.value)


def test_devices_pipes_and_symlinks_are_judged_by_what_they_are(tmp_path: Path) -> None:
    import os

    assert writable_file("--json", Path("/dev/null")) == Path("/dev/null")  # worked before the checks: still does
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    assert writable_file("--json", fifo) == fifo
    folder = tmp_path / "a_folder"
    folder.mkdir()
    to_folder = tmp_path / "link_to_folder"
    to_folder.symlink_to(folder)
    with pytest.raises(UsageError, match="is a folder"):
        writable_file("--json", to_folder)
    dangling = tmp_path / "dangling"
    dangling.symlink_to(tmp_path / "missing_folder" / "x.json")  # would create in a folder that does not exist
    assert writable_file("--json", dangling) == dangling  # its target's folder can be created under tmp_path
    blocked = tmp_path / "blocked"
    (tmp_path / "a_file").write_text("x")
    blocked.symlink_to(tmp_path / "a_file" / "x.json")  # the target's parent is a file: nothing can go there
    with pytest.raises(UsageError, match="is not a folder"):
        writable_file("--json", blocked)


def test_calibrate_checks_its_output_paths_before_the_robot_moves(tmp_path: Path,
                                                                capsys: pytest.CaptureFixture[str]) -> None:
    started = time.monotonic()
    assert main(["calibrate", "--out", str(tmp_path)]) == 2
    assert main(["calibrate", "--json", str(tmp_path)]) == 2
    assert main(["calibrate", "--seed", "-1"]) == 2
    err = capsys.readouterr().err
    assert f"--out {tmp_path}: is a folder" in err and f"--json {tmp_path}: is a folder" in err and "--seed -1" in err
    assert time.monotonic() - started < 3.0  # no simulator started (that takes seconds)
