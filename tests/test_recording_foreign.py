"""Files that are not rvc-bt recordings of this version are refused by name, before a replay or a report
reads them as if they were; an unreadable file is a usage error (review of session 17: each read as an
empty or cut-short recording, or ended in a traceback, before)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.writer import Writer

from rvc_bt.errors import UsageError
from rvc_bt.recording import read_recording
from rvc_bt.recording.schemas import RECORDING_VERSION

ROOT = Path(__file__).resolve().parents[1]


def _mcap(path: Path, topic: str, payloads: list[bytes], encoding: str = "json") -> Path:
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start()
        schema = writer.register_schema("X", "jsonschema", b"{}")
        channel = writer.register_channel(topic, encoding, schema)
        for i, payload in enumerate(payloads):
            writer.add_message(channel, log_time=i * 10**8, data=payload, publish_time=i * 10**8)
        writer.finish()
    return path


FOREIGN = [
    ("ros_cdr", "/tf", [b"\x00\x01\x00\x00\xff\xfe\x80" * 3] * 3, "cdr", "is not a JSON object"),
    ("other_json", "/foo", [json.dumps({"a": i}).encode() for i in range(3)], "json", "no /rvc/meta"),
    ("state_only", "/rvc/robot/state", [json.dumps({"seq": i}).encode() for i in range(3)], "json", "no /rvc/meta"),
    ("json_list", "/rvc/bt/snapshot", [b"[1, 2, 3]"] * 3, "json", "is not a JSON object"),
]


@pytest.mark.parametrize(("name", "topic", "payloads", "encoding", "words"), FOREIGN, ids=[c[0] for c in FOREIGN])
def test_another_tool_s_mcap_file_is_not_an_rvc_bt_recording(tmp_path: Path, name: str, topic: str,
                                                             payloads: list[bytes], encoding: str, words: str) -> None:
    path = _mcap(tmp_path / f"{name}.mcap", topic, payloads, encoding)
    with pytest.raises(UsageError, match="not an rvc-bt recording") as err:
        read_recording(path)
    assert words in str(err.value) and str(path) in str(err.value)
    proc = subprocess.run([sys.executable, "-m", "rvc_bt.cli", "replay", str(path), "--at", "0"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "not an rvc-bt recording" in proc.stderr, proc.stderr[-1500:]
    assert "Traceback" not in proc.stderr


def test_another_recording_version_is_refused(tmp_path: Path) -> None:
    path = _mcap(tmp_path / "v9.mcap", "/rvc/meta", [json.dumps({"version": 9, "trial_id": "x"}).encode()])
    with pytest.raises(UsageError, match=f"recording version 9, expected {RECORDING_VERSION}"):
        read_recording(path)


def test_a_recording_of_this_version_with_no_other_message_reads(tmp_path: Path) -> None:
    path = _mcap(tmp_path / "meta.mcap", "/rvc/meta", [json.dumps({"version": RECORDING_VERSION}).encode()])
    rec = read_recording(path)
    assert rec.complete and rec.meta["version"] == RECORDING_VERSION


def test_an_unreadable_file_is_a_usage_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = _mcap(tmp_path / "locked.mcap", "/rvc/meta", [json.dumps({"version": RECORDING_VERSION}).encode()])
    real_open = Path.open

    def refuse(self: Path, *args: object, **kwargs: object) -> object:
        if self == path:
            raise PermissionError(13, "Permission denied", str(self))
        return real_open(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(Path, "open", refuse)  # as root, chmod 000 would not stop the read
    with pytest.raises(UsageError, match="cannot read: Permission denied"):
        read_recording(path)


def test_a_file_that_is_no_video_is_bad_input_for_the_replay_driver(tmp_path: Path) -> None:
    junk = tmp_path / "junk.avi"
    junk.write_text("junk")
    proc = subprocess.run([sys.executable, "-m", "drivers", "replay", str(junk), "--px-per-mm", "100"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-1500:])
    assert "cannot open video" in proc.stderr and "Traceback" not in proc.stderr
