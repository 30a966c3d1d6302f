"""Read a trial recording back, whole or cut short: messages by topic in time order, frames on demand.

Reads the file sequentially (MCAP's stream reader), so a recording without its footer (a crash, a kill)
yields every message up to the last flushed chunk and says `complete=False`.
"""

from __future__ import annotations

import base64
import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader

from rvc_bt.errors import UsageError
from rvc_bt.recording.schemas import RECORDING_VERSION


@dataclass
class Recording:
    """A decoded recording: `topics[topic]` is a list of (log_time_s, data) in time order."""

    path: Path
    complete: bool
    meta: dict[str, Any]
    topics: dict[str, list[tuple[float, dict[str, Any]]]] = field(default_factory=dict)
    schemas: dict[str, str] = field(default_factory=dict)  # topic → schema name
    problem: str = ""  # why reading stopped early, if it did
    corrupt: bool = False  # reading stopped at data whose checksum is wrong (not a clean cut)

    @property
    def shortfall(self) -> str:
        """How the file falls short of a finished recording, for a note: "" when it is complete."""
        if self.complete:
            return ""
        if self.corrupt:
            return f"is corrupt ({self.problem}); read up to the damaged part"
        return "was cut short (no footer: still being written, or its run crashed)"

    def series(self, topic: str) -> list[dict[str, Any]]:
        """The data of every message on `topic`, in time order (empty if none)."""
        return [data for _t, data in self.topics.get(topic, [])]

    def count(self, topic: str) -> int:
        return len(self.topics.get(topic, []))

    @property
    def frames(self) -> list[dict[str, Any]]:
        """The frame headers (seq, stamp_s, width, height, px_per_mm), in time order."""
        return self.series("/rvc/camera/frame_header")

    def frame_image(self, index: int) -> np.ndarray:
        """Decode frame `index` (BGR uint8, HxWx3)."""
        data = self.topics["/rvc/camera/frame"][index][1]
        image = cv2.imdecode(np.frombuffer(base64.b64decode(data["data"]), np.uint8), cv2.IMREAD_COLOR)
        if image is None:
            raise UsageError(f"{self.path}: frame {index} is not a decodable {data.get('format')!r} image")
        return image

    def frame_jpeg(self, index: int) -> bytes:
        return base64.b64decode(self.topics["/rvc/camera/frame"][index][1]["data"])

    def events(self, kind: str | None = None, source: str | None = None) -> list[dict[str, Any]]:
        """Events, optionally of one type and/or source ("sim", "executive")."""
        return [e for e in self.series("/rvc/events")
                if (kind is None or e["type"] == kind) and (source is None or e["source"] == source)]

    @property
    def duration_s(self) -> float:
        stamps = [t for msgs in self.topics.values() for t, _ in msgs if t > 0]
        return max(stamps) - min(stamps) if stamps else 0.0


def read_recording(path: str | Path) -> Recording:
    """Read every message of a recording (blocks; a 20 s trial takes well under a second).

    Raises:
        UsageError: the file is missing, a folder, unreadable, not an MCAP file at all, or an MCAP file that
            rvc-bt did not write (no `/rvc/meta`) or wrote in another recording version.
    """
    path = Path(path)
    if path.is_dir():
        raise UsageError(f"recording {str(path)!r}: is a folder, not a recording (expected an .mcap file)")
    if not path.exists():
        raise UsageError(f"recording {str(path)!r}: no such file")
    if not path.is_file():
        raise UsageError(f"recording {str(path)!r}: is not a regular file")
    channels: dict[int, str] = {}
    schema_names: dict[int, str] = {}
    topics: dict[str, list[tuple[float, dict[str, Any]]]] = {}
    schemas: dict[str, str] = {}
    meta: dict[str, Any] = {}
    complete = corrupt = False
    problem = ""
    try:
        f = path.open("rb")
    except OSError as exc:
        raise UsageError(f"recording {str(path)!r}: cannot read: {exc.strerror or exc}") from exc
    with f:
        head = f.read(8)
        if not head.startswith(b"\x89MCAP"):
            raise UsageError(f"recording {str(path)!r}: not an MCAP file (starts with {head!r})")
        f.seek(0)
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schema_names[record.id] = record.name
                elif isinstance(record, Channel):
                    channels[record.id] = record.topic
                    schemas[record.topic] = schema_names.get(record.schema_id, "")
                elif isinstance(record, Message):
                    topic = channels.get(record.channel_id)
                    if topic is not None:
                        topics.setdefault(topic, []).append((record.log_time / 1e9, _message_data(path, topic,
                                                                                                    record)))
                elif isinstance(record, Metadata) and record.name == "trial":
                    meta.update({k: _maybe_json(v) for k, v in record.metadata.items()})
                elif isinstance(record, Footer):
                    complete = True
        except UsageError:  # a message that is not ours (a UsageError is a ValueError: not "cut short")
            raise
        except CRCValidationError as exc:  # damaged, not cut: keep what was read before it, and say so
            corrupt, problem = True, f"{exc}"
        # cut short (a crash, even inside the index at the end): keep what was read
        except (McapError, EOFError, ValueError, OSError, struct.error) as exc:
            problem = f"{type(exc).__name__}: {exc}"
        except Exception as exc:  # the chunk's decompressor refused it (zstd, lz4): damaged, keep what was read
            corrupt, problem = True, f"{type(exc).__name__}: {exc}"
    for msgs in topics.values():
        msgs.sort(key=lambda item: item[0])
    if not meta and topics.get("/rvc/meta"):
        meta = dict(topics["/rvc/meta"][0][1])
    _check_ours(path, meta, topics)
    return Recording(path=path, complete=complete, meta=meta, topics=topics, schemas=schemas, problem=problem,
                     corrupt=corrupt)


def _message_data(path: Path, topic: str, record: Message) -> dict[str, Any]:
    """A message's JSON object. Its chunk's checksum held, so anything else is another tool's data."""
    try:
        data = json.loads(record.data)
    except ValueError:
        data = None
    if not isinstance(data, dict):
        raise UsageError(f"recording {str(path)!r}: not an rvc-bt recording (a message on {topic} at "
                         f"{record.log_time / 1e9:.3f} s is not a JSON object)")
    return data


def _check_ours(path: Path, meta: dict[str, Any], topics: dict[str, list[tuple[float, dict[str, Any]]]]) -> None:
    """Refuse an MCAP file another tool wrote (messages but no `/rvc/meta`) or another recording version.
    A file with no message at all is a recording cut before its first flush, and passes."""
    if topics and "/rvc/meta" not in topics and not meta:
        shown = ", ".join(sorted(topics)[:5]) + (" ..." if len(topics) > 5 else "")
        raise UsageError(f"recording {str(path)!r}: not an rvc-bt recording (no /rvc/meta; its topics: {shown})")
    version = meta.get("version")
    if meta and version != RECORDING_VERSION:
        raise UsageError(f"recording {str(path)!r}: recording version {version!r}, expected {RECORDING_VERSION} "
                         "(written by another rvc-bt version)")


def _maybe_json(text: str) -> Any:
    try:
        return json.loads(text)
    except ValueError:
        return text
