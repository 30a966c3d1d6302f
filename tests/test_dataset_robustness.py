"""The puncture dataset under bad conditions: a write that fails (full disk, file-size limit) keeps the old
dataset whole and names the path (exit 1); a truncated or corrupt dataset, a file or a missing folder given
as the dataset is refused naming the file (UsageError, exit 2); a seed the file cannot store and a crop size
out of range are refused before any work, a crop size `train puncture` refuses is warned about before it;
the simulated robot's per-clip info line does not break the progress bar."""

from __future__ import annotations

import errno
import json
import os
import resource
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import structlog

from rvc_bt.cli import main
from rvc_bt.datasets.puncture import (
    EYES_PER_SEED,
    MAX_SEED,
    arrays_digest,
    eye_seed_for,
    generate_puncture_dataset,
    load_puncture_dataset,
)
from rvc_bt.errors import UsageError
from rvc_bt.log import configure_logging

ROOT = Path(__file__).resolve().parents[1]
FILES = ["clips.npz", "manifest.json"]


@pytest.fixture(scope="module")
def made(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A one-clip dataset, made once; tests copy it."""
    out = tmp_path_factory.mktemp("made") / "data"
    generate_puncture_dataset(out, seed=3, clips=1)
    return out


def _copy(made: Path, where: Path) -> Path:
    shutil.copytree(made, where)
    return where


def _contents(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _disk_full_midway(file: Any, *_args: Any, **_kwargs: Any) -> None:
    """np.savez_compressed that writes part of an archive, then finds the disk full."""
    partial = b"PK\x03\x04" + bytes(4000)
    if hasattr(file, "write"):
        file.write(partial)
    else:
        Path(file).write_bytes(partial)
    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_write_that_fails_midway_keeps_the_old_dataset_and_names_the_path(
        made: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    out = _copy(made, tmp_path / "d")
    before = _contents(out)
    monkeypatch.setattr(np, "savez_compressed", _disk_full_midway)
    code = main(["dataset", "puncture", "--out", str(out), "--clips", "1", "--seed", "4", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 1
    assert f"{out / 'clips.npz'}" in err and "No space left on device" in err and "unchanged" in err
    assert "Traceback" not in err
    assert _contents(out) == before  # old files byte for byte, no temporary file left beside them
    assert load_puncture_dataset(out).manifest["seed"] == 3


def test_a_failed_write_into_a_new_folder_leaves_no_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(np, "savez_compressed", _disk_full_midway)
    out = tmp_path / "new"
    with pytest.raises(OSError, match="nothing was written") as e:
        generate_puncture_dataset(out, seed=4, clips=1)
    assert str(out / "clips.npz") in str(e.value)
    assert list(out.iterdir()) == []


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_FSIZE semantics checked on Linux")
def test_a_file_size_limit_keeps_the_old_dataset(made: Path, tmp_path: Path) -> None:
    """The real thing (`ulimit -f`): the archive write fails with EFBIG, Python ignores SIGXFSZ."""
    out = _copy(made, tmp_path / "d")
    before = _contents(out)

    def limit_file_size() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (20_000, 20_000))

    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "--log-level", "warning", "dataset", "puncture",
                           "--out", str(out), "--clips", "1", "--seed", "4", "--no-progress"],
                          cwd=ROOT, capture_output=True, text=True, timeout=120, preexec_fn=limit_file_size)
    assert proc.returncode == 1, proc.stderr
    assert f"could not write {out / 'clips.npz'}" in proc.stderr and "unchanged" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert _contents(out) == before


def assert_refused(path: Path, *words: str) -> str:
    """Assert that loading `path` raises UsageError whose message holds every one of `words`; the message."""
    with pytest.raises(UsageError) as e:
        load_puncture_dataset(path)
    message = str(e.value)
    for word in words:
        assert word in message, message
    return message


def test_a_truncated_archive_is_refused_naming_it_and_how_to_regenerate(made: Path, tmp_path: Path) -> None:
    bad = _copy(made, tmp_path / "bad")
    data = (made / "clips.npz").read_bytes()
    (bad / "clips.npz").write_bytes(data[: len(data) // 2])  # `head -c N clips.npz`
    assert_refused(bad, str(bad / "clips.npz"), "truncated or corrupt",
             f"rvc-bt dataset puncture --out {bad} --seed 3 --clips 1")


@pytest.mark.parametrize("where", [0.001, 0.5, -40], ids=["deflate-stream", "crc", "central-directory"])
def test_a_damaged_archive_is_refused_naming_it(made: Path, tmp_path: Path, where: float) -> None:
    bad = _copy(made, tmp_path / "bad")
    data = bytearray((made / "clips.npz").read_bytes())
    offset = int(where) if where < 0 else 64 + int(where * (len(data) - 64))
    data[offset] ^= 0xFF
    (bad / "clips.npz").write_bytes(bytes(data))
    assert_refused(bad, str(bad / "clips.npz"), "rvc-bt dataset puncture")


def test_an_archive_without_a_needed_array_is_refused(made: Path, tmp_path: Path) -> None:
    bad = _copy(made, tmp_path / "bad")
    with np.load(made / "clips.npz") as npz:
        arrays = {name: npz[name] for name in npz.files if name != "crops"}
    np.savez_compressed(bad / "clips.npz", **arrays)  # type: ignore[arg-type]
    manifest = json.loads((made / "manifest.json").read_text())
    manifest["sha256"] = arrays_digest(arrays)  # consistent with the file: only the array is missing
    (bad / "manifest.json").write_text(json.dumps(manifest))
    assert_refused(bad, str(bad / "clips.npz"), "crops")


def test_a_single_array_file_and_a_manifest_that_is_not_an_object_are_refused(made: Path, tmp_path: Path) -> None:
    bad = _copy(made, tmp_path / "bad")
    with open(bad / "clips.npz", "wb") as fh:
        np.save(fh, np.zeros(3))
    assert_refused(bad, str(bad / "clips.npz"), "single array")
    bad2 = _copy(made, tmp_path / "bad2")
    (bad2 / "manifest.json").write_text("[1, 2]")
    assert_refused(bad2, str(bad2 / "manifest.json"), "JSON object")
    (bad2 / "manifest.json").write_text('{"seed": 3,')  # cut short
    assert_refused(bad2, str(bad2 / "manifest.json"), "truncated or corrupt")


def test_a_file_or_a_missing_folder_as_the_dataset_is_named_as_such(made: Path, tmp_path: Path) -> None:
    message = assert_refused(made / "clips.npz", "is a file, not a dataset folder")
    assert "is missing" not in message
    message = assert_refused(tmp_path / "nowhere", str(tmp_path / "nowhere"), "no such folder")
    assert "is missing" not in message


def test_a_seed_the_dataset_cannot_store_is_refused_before_any_work(
        tmp_path: Path, nothing_starts: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["dataset", "puncture", "--out", str(tmp_path / "d"), "--seed", "99999999999999999999"])
    err = capsys.readouterr().err
    assert code == 2
    assert "--seed 99999999999999999999" in err and f"0..{MAX_SEED}" in err and "Traceback" not in err
    assert nothing_starts == []
    assert not (tmp_path / "d").exists()


def test_the_seed_range_is_what_the_file_stores(tmp_path: Path) -> None:
    assert eye_seed_for(MAX_SEED, EYES_PER_SEED - 1) <= np.iinfo(np.int64).max
    with pytest.raises(UsageError, match=r"--seed 922337203685377: expected an integer in 0\.\.922337203685376"):
        generate_puncture_dataset(tmp_path / "over", seed=MAX_SEED + 1, clips=1)
    assert not (tmp_path / "over").exists()
    manifest = generate_puncture_dataset(tmp_path / "max", seed=MAX_SEED, clips=1)
    assert manifest["eye_seeds"] == [eye_seed_for(MAX_SEED, 0)]


def test_a_crop_size_out_of_range_is_refused_before_any_work(
        tmp_path: Path, nothing_starts: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["dataset", "puncture", "--out", str(tmp_path / "d"), "--crop-px", "16"])
    assert code == 2
    assert "--crop-px 16" in capsys.readouterr().err
    assert nothing_starts == []


@pytest.mark.parametrize(("crop_px", "warned"), [(96, True), (64, False)])
def test_a_crop_size_train_refuses_is_warned_about_before_the_work(
        crop_px: int, warned: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
        capsys: pytest.CaptureFixture[str]) -> None:
    import rvc_bt.datasets.puncture

    seen_before: list[str] = []

    def fake(*_args: Any, **_kwargs: Any) -> dict[str, Any]:
        seen_before.append(capsys.readouterr().err)
        counts = {"puncture": 0, "no_puncture_insertion": 0, "contact_only": 0}
        return {"clips": 1, "frames": 1, "counts": counts, "sha256": "0" * 64}

    monkeypatch.setattr(rvc_bt.datasets.puncture, "generate_puncture_dataset", fake)
    code = main(["dataset", "puncture", "--out", str(tmp_path / "d"), "--crop-px", str(crop_px)])
    assert code == 0 and len(seen_before) == 1
    if warned:
        assert f"--crop-px {crop_px}" in seen_before[0] and "train puncture" in seen_before[0]
        assert "64 px" in seen_before[0]
    else:
        assert "warning" not in seen_before[0]


def test_the_robots_info_line_is_hidden_while_the_progress_bar_shows(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["dataset", "puncture", "--out", str(tmp_path / "a"), "--clips", "1", "--seed", "4"]) == 0
    err = capsys.readouterr().err
    assert "puncture clips" in err and "puncture dataset written" in err  # the bar, and our own line
    assert "robot owned" not in err
    assert len(structlog.get_config()["processors"]) == len(_fresh_processors())  # the filter is gone again
    assert main(["dataset", "puncture", "--out", str(tmp_path / "b"), "--clips", "1", "--seed", "4",
                 "--no-progress"]) == 0
    assert "robot owned" in capsys.readouterr().err  # no bar: nothing hidden


def _fresh_processors() -> list[Any]:
    """The processor chain `configure_logging` installs (what `main` set up before the command ran)."""
    configure_logging("json", "info")
    return list(structlog.get_config()["processors"])


def test_a_written_dataset_leaves_only_its_two_files_with_the_usual_mode(made: Path) -> None:
    assert sorted(p.name for p in made.iterdir()) == FILES
    mask = os.umask(0o022)
    os.umask(mask)
    for name in FILES:
        assert (made / name).stat().st_mode & 0o777 == 0o666 & ~mask
    assert zipfile.is_zipfile(made / "clips.npz")
