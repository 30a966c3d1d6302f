"""The one wire codec of rvc-bt: message types and their envelope, as docs/wire.md specifies.

Envelope (little-endian): magic ``b"RVCW"``, u16 version, u16 message type, u32 header length, a UTF-8
JSON object (the fields), then a binary blob (raw or JPEG pixels; empty for every type but Frame).

`encode` raises WireError for a message that breaks its own contract (a sender bug); `decode` never raises
for bad input: it returns a WireError naming the message kind, the field, and expected against actual.
"""

from __future__ import annotations

import contextlib
import json
import math
import numbers
import re
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar, cast

import cv2
import numpy as np
import orjson

from rvc_bt.errors import WireError, short_repr
from rvc_bt.model.description import RobotDescription, ToolFrames

WIRE_VERSION: int = 1
MAGIC: bytes = b"RVCW"
_PREFIX = struct.Struct("<4sHHI")  # magic, version, message type, header length
PREFIX_BYTES: int = _PREFIX.size
DEFAULT_JPEG_QUALITY = 90

ENCODINGS = ("mono8", "bgr8", "jpeg")
ROBOT_MODES = ("ok", "stopped", "estopped")


# ---------------------------------------------------------------------------------------------- messages


@dataclass(frozen=True, eq=False)
class Frame:
    """One microscope image with its header; `image` is HxW (mono8) or HxWx3 (bgr8) uint8, C-contiguous.

    encoding "jpeg" on a Frame you build means "bgr8 pixels, send compressed"; a received JPEG frame
    decodes to "bgr8" (or "mono8" when a grey image was compressed). A decoded image is read-only (a
    zero-copy view of the payload): copy it before drawing on it.
    """

    seq: int
    stamp_s: float
    width: int
    height: int
    encoding: str
    px_per_mm: float
    image: np.ndarray

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Frame):
            return NotImplemented
        same_header = (self.seq, self.stamp_s, self.width, self.height, self.encoding, self.px_per_mm) == (
            other.seq, other.stamp_s, other.width, other.height, other.encoding, other.px_per_mm)
        return same_header and np.array_equal(self.image, other.image)

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class CameraInfo:
    """What a camera serves on its info queryable: resolution, px/mm prior, nominal frame rate."""

    width: int
    height: int
    px_per_mm: float
    frame_rate_hz: float
    name: str = "microscope"


@dataclass(frozen=True)
class RobotState:
    """Joint positions (m or rad) and velocities, the robot's mode, and what it did with commands."""

    seq: int
    stamp_s: float
    q: tuple[float, ...]
    dq: tuple[float, ...]
    mode: str
    last_command_seq: int = -1
    rejected_commands: int = 0


@dataclass(frozen=True)
class RobotCommand:
    """Joint velocities to hold until `deadline_s` (same clock as `stamp_s`); the robot stops after it."""

    seq: int
    stamp_s: float
    deadline_s: float
    dq: tuple[float, ...]
    sender: str = "executive"


@dataclass(frozen=True)
class EStop:
    """Latched emergency stop; engaged=False is the explicit reset."""

    engaged: bool
    source: str
    stamp_s: float


@dataclass(frozen=True)
class Goal:
    """A goal pixel in the microscope image (u right, v down)."""

    u_px: float
    v_px: float
    source: str
    stamp_s: float


@dataclass(frozen=True)
class JsonMessage:
    """A generic JSON payload tagged with a kind (e.g. "snapshot", "truth", "sim_control")."""

    kind: str
    data: dict[str, Any] = field(default_factory=dict)


Message = Frame | CameraInfo | RobotState | RobotCommand | EStop | Goal | JsonMessage | RobotDescription
M = TypeVar("M")

# Message type numbers are part of the contract: never reuse or renumber one.
MESSAGE_TYPES: dict[type, int] = {
    Frame: 1, CameraInfo: 2, RobotState: 3, RobotCommand: 4, RobotDescription: 5, EStop: 6, Goal: 7,
    JsonMessage: 8,
}
_TYPE_BY_ID: dict[int, type] = {v: k for k, v in MESSAGE_TYPES.items()}


# ---------------------------------------------------------------------------------------------- field checks


class _FieldError(Exception):
    """Internal: one field failed; turned into a WireError naming the message kind."""

    def __init__(self, name: str, expected: str, actual: object) -> None:
        super().__init__(f"field {name!r}: expected {expected}, got {short_repr(actual, 80)}")



def _get(src: Mapping[str, Any], name: str) -> Any:
    if name not in src:
        raise _FieldError(name, "a value", "nothing (field missing)")
    return src[name]


def _int(src: Mapping[str, Any], name: str, minimum: int | None = None) -> int:
    value = _get(src, name)
    if type(value) is not int and (isinstance(value, bool) or not isinstance(value, numbers.Integral)):
        raise _FieldError(name, "an integer", value)
    if minimum is not None and value < minimum:
        raise _FieldError(name, f"an integer >= {minimum}", value)
    return int(value)


def _real(value: Any) -> float | None:
    """`value` as a float if it is a finite real number (not a bool), else None."""
    if type(value) is float:  # the common case, without the ABC check below (~1 µs a number)
        return value if math.isfinite(value) else None
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return None
    try:
        out = float(value)
    except OverflowError:  # an integer of hundreds of digits: no float holds it, so it is not finite
        return None
    return out if math.isfinite(out) else None


def _float(src: Mapping[str, Any], name: str, positive: bool = False) -> float:
    value = _get(src, name)
    out = _real(value)
    if out is None or (positive and out <= 0.0):
        raise _FieldError(name, "a finite positive number" if positive else "a finite number", value)
    return out


def _floats(src: Mapping[str, Any], name: str, length: int | None = None) -> tuple[float, ...]:
    value = _get(src, name)
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list | tuple):
        raise _FieldError(name, "a list of finite numbers", value)
    # The common case (plain floats, every state and command): a finite sum means no term is NaN or ±inf
    # (an overflowing sum of finite terms only sends them to the exact check below). ~10× faster.
    if all(type(v) is float for v in value) and math.isfinite(sum(value)):
        if length is not None and len(value) != length:
            raise _FieldError(name, f"{length} numbers", value)
        return tuple(value)
    out = tuple(_real(v) for v in value)
    if any(v is None for v in out):
        raise _FieldError(name, "a list of finite numbers", value)
    if length is not None and len(out) != length:
        raise _FieldError(name, f"{length} numbers", value)
    return cast(tuple[float, ...], out)


def _str(src: Mapping[str, Any], name: str, choices: tuple[str, ...] | None = None,
         nonempty: bool = False) -> str:
    value = _get(src, name)
    if not isinstance(value, str):
        raise _FieldError(name, "a string", value)
    if choices is not None and value not in choices:
        raise _FieldError(name, f"one of {list(choices)}", value)
    if nonempty and not value:
        raise _FieldError(name, "a non-empty string", value)
    return value


def _bool(src: Mapping[str, Any], name: str) -> bool:
    value = _get(src, name)
    if not isinstance(value, bool | np.bool_):
        raise _FieldError(name, "true or false", value)
    return bool(value)


def _find_nonfinite(data: Any, path: str) -> str | None:
    """Path of the first NaN/inf inside nested JSON data, or None. `_scan_json` answers that ~3× faster
    than the walk, which then only runs to name the bad field."""
    return _first_nonfinite(data, path) if _scan_json(data) == _NON_FINITE else None


# What `_scan_json` finds in nested JSON data: only plain types with finite floats (0), a float that is NaN or
# infinite, or else a value of another type (a float or dict subclass, a dataclass, an Enum, a datetime...).
_NON_FINITE = 1
_NOT_PLAIN = 2


def _scan_json(obj: Any) -> int:
    """0 when the data holds only dict, list, tuple, str, int, float, bool and None with every float finite:
    what orjson writes as `json` would. `_NON_FINITE` when any float a JSON encoder would see (subclasses
    and floats inside subclassed containers included) is NaN or infinite. Else `_NOT_PLAIN`: `json` then
    writes it or refuses it, as it always did (orjson writes dataclasses, Enums and datetimes, and would
    write a NaN inside them as null)."""
    kind = type(obj)
    if kind is float:
        return 0 if obj - obj == 0.0 else _NON_FINITE  # NaN for NaN and for ±inf
    if kind is str or kind is int or kind is bool or obj is None:
        return 0
    found = 0
    if kind is dict:
        items = obj.values()
    elif kind is list or kind is tuple:
        items = obj
    elif isinstance(obj, float):
        return _NOT_PLAIN if math.isfinite(obj) else _NON_FINITE
    elif isinstance(obj, dict):
        items, found = obj.values(), _NOT_PLAIN
    elif isinstance(obj, list | tuple):
        items, found = obj, _NOT_PLAIN
    else:
        return _NOT_PLAIN
    for v in items:
        t = type(v)
        if t is float:
            if v - v != 0.0:
                return _NON_FINITE
        elif t is not str and t is not int and v is not None:
            inner = _scan_json(v)
            if inner == _NON_FINITE:
                return inner
            found |= inner
    return found


def _first_nonfinite(obj: Any, path: str) -> str | None:
    """Path of the first NaN/inf inside nested JSON data, or None (the walk itself)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return path
    if isinstance(obj, dict):
        for k, v in obj.items():
            found = _first_nonfinite(v, f"{path}.{k}")
            if found:
                return found
    elif isinstance(obj, list | tuple):
        for i, v in enumerate(obj):
            found = _first_nonfinite(v, f"{path}[{i}]")
            if found:
                return found
    return None


# ------------------------------------------------------------------- per-type fields (shared by both ways)
# Each takes a mapping (a decoded JSON header, or vars(message) when encoding) and returns the validated,
# normalized constructor arguments, so encode and decode enforce one and the same contract.


def _fields_camera_info(src: Mapping[str, Any]) -> dict[str, Any]:
    return {"width": _int(src, "width", 1), "height": _int(src, "height", 1),
            "px_per_mm": _float(src, "px_per_mm", positive=True),
            "frame_rate_hz": _float(src, "frame_rate_hz", positive=True), "name": _str(src, "name")}


def _fields_robot_state(src: Mapping[str, Any]) -> dict[str, Any]:
    q = _floats(src, "q")
    return {"seq": _int(src, "seq", 0), "stamp_s": _float(src, "stamp_s"), "q": q,
            "dq": _floats(src, "dq", len(q)), "mode": _str(src, "mode", ROBOT_MODES),
            "last_command_seq": _int(src, "last_command_seq", -1),
            "rejected_commands": _int(src, "rejected_commands", 0)}


def _fields_robot_command(src: Mapping[str, Any]) -> dict[str, Any]:
    return {"seq": _int(src, "seq", 0), "stamp_s": _float(src, "stamp_s"),
            "deadline_s": _float(src, "deadline_s"), "dq": _floats(src, "dq"), "sender": _str(src, "sender")}


def _fields_estop(src: Mapping[str, Any]) -> dict[str, Any]:
    return {"engaged": _bool(src, "engaged"), "source": _str(src, "source"),
            "stamp_s": _float(src, "stamp_s")}


def _fields_goal(src: Mapping[str, Any]) -> dict[str, Any]:
    return {"u_px": _float(src, "u_px"), "v_px": _float(src, "v_px"), "source": _str(src, "source"),
            "stamp_s": _float(src, "stamp_s")}


class _NonFinite(ValueError):
    """Raised while parsing a JsonMessage header at the first number that is NaN or infinite."""


def _finite_float(text: str) -> float:
    value = float(text)
    if value - value != 0.0:  # inf or NaN (a literal that overflows, as 1e999)
        raise _NonFinite(text)
    return value


def _no_constant(text: str) -> float:
    raise _NonFinite(text)


# Parses JSON refusing NaN, Infinity and numbers that overflow to infinity, as it reads them (~5 µs on a
# truth record, a sixth of walking the parsed data for them); the walk then only runs to name the field.
_FINITE_JSON = json.JSONDecoder(parse_float=_finite_float, parse_constant=_no_constant)

# An integer literal of 19 digits or more (no fraction, no exponent): it may not fit in 64 bits, which orjson
# reads as a float where json keeps the integer, so such a header is read by json (a string holding such a
# run of digits is too: the same result, only slower).
_LONG_INTEGER = re.compile(rb"(?<![\d.])\d{19,}(?![\d.eE])")


def _fields_json(src: Mapping[str, Any], finite_checked: bool = False) -> dict[str, Any]:
    """`finite_checked`: the caller knows the data holds no NaN or infinity (decode parsed it refusing them,
    with orjson or `_FINITE_JSON`; encode scanned it), so it is not checked again. Else the walk names the
    first bad field."""
    data = _get(src, "data")
    if not isinstance(data, dict):
        raise _FieldError("data", "a JSON object", data)
    bad = None if finite_checked else _find_nonfinite(data, "data")
    if bad:
        raise _FieldError(bad, "a finite number", "NaN or infinity")
    return {"kind": _str(src, "kind", nonempty=True), "data": data}


def _fields_description(src: Mapping[str, Any]) -> dict[str, Any]:
    frames = _get(src, "frames")
    if isinstance(frames, ToolFrames):
        frames = vars(frames)
    if not isinstance(frames, dict):
        raise _FieldError("frames", "an object {tip, elbow, shaft}", frames)
    names = {k: _str(frames, k, nonempty=True) for k in ("tip", "elbow", "shaft")}
    accel = _floats(src, "accel_limits")
    if any(a <= 0 for a in accel):
        raise _FieldError("accel_limits", "positive numbers", list(accel))
    urdf = _str(src, "urdf")
    if not urdf.strip():
        raise _FieldError("urdf", "URDF text", "an empty string")
    return {"urdf": urdf, "trocar_m": _floats(src, "trocar_m", 3), "frames": names, "accel_limits": accel}


def _fields_frame_header(src: Mapping[str, Any]) -> dict[str, Any]:
    return {"seq": _int(src, "seq", 0), "stamp_s": _float(src, "stamp_s"), "width": _int(src, "width", 1),
            "height": _int(src, "height", 1), "encoding": _str(src, "encoding", ENCODINGS),
            "px_per_mm": _float(src, "px_per_mm", positive=True)}


_FIELDS: dict[type, Callable[[Mapping[str, Any]], dict[str, Any]]] = {
    CameraInfo: _fields_camera_info, RobotState: _fields_robot_state, RobotCommand: _fields_robot_command,
    EStop: _fields_estop, Goal: _fields_goal, JsonMessage: _fields_json,
    RobotDescription: _fields_description,
}


# ---------------------------------------------------------------------------------------------- encode


def encode(message: object, *, jpeg_quality: int | None = None, unchecked: bool = False) -> bytes:
    """Serialize a message into one payload (docs/wire.md).

    Args:
        message: any of the message types above, or a RobotDescription.
        jpeg_quality: 1..100 to send a Frame as JPEG (wire encoding "jpeg"); only valid for Frame.
        unchecked: skip field validation (tests use it to craft well-formed but invalid payloads).

    Raises:
        WireError: the message breaks its contract (names the kind, field, expected and actual).
    """
    kind = type(message)
    type_id = MESSAGE_TYPES.get(kind)
    if type_id is None:
        raise WireError(f"encode: {kind.__name__} is not a wire message (expected one of "
                        f"{[t.__name__ for t in MESSAGE_TYPES]})")
    if jpeg_quality is not None and kind is not Frame:
        raise WireError(f"encode {kind.__name__}: jpeg_quality applies to Frame only, got {jpeg_quality!r}")
    plain = True  # the header holds only plain JSON types (`_scan_json`)
    try:
        if isinstance(message, Frame):
            header, blob = _frame_parts(message, jpeg_quality, unchecked)
        else:
            src = vars(message)
            if unchecked:
                header = dict(src)
            elif kind is JsonMessage:  # its data may hold anything; a NaN in it is refused by name here
                scan = _scan_json(src.get("data"))
                header = _fields_json(src, finite_checked=scan != _NON_FINITE)
                plain = scan == 0
            else:  # rebuilt from checked plain values
                header = _FIELDS[kind](src)
            if isinstance(message, RobotDescription):
                header["frames"] = vars(message.frames) if unchecked else header["frames"]
            blob = b""
        # unchecked headers keep json's NaN literals: tests craft such payloads to see them refused
        text = json.dumps(header, separators=(",", ":")).encode("utf-8") if unchecked else _dumps(header, plain)
    except _FieldError as exc:
        raise WireError(f"encode {kind.__name__}: {exc}") from None
    except (TypeError, ValueError) as exc:
        raise WireError(f"encode {kind.__name__}: not JSON-serializable: {exc}") from exc
    return b"".join((_envelope_head(type_id, text), blob))


def _dumps(header: dict[str, Any], plain: bool = True) -> bytes:
    """Compact UTF-8 JSON of a checked header (no NaN or infinity left in it, which orjson would write as
    null). orjson is ~10× faster than json on the numbers of states and truth records. json writes what is
    not `plain` (`_scan_json`) and what orjson refuses (keys that are not strings, integers beyond 64 bits),
    so it accepts and refuses what it always did."""
    if plain:
        with contextlib.suppress(orjson.JSONEncodeError):  # json writes what orjson refuses
            return orjson.dumps(header)
    return json.dumps(header, separators=(",", ":"), allow_nan=False).encode("utf-8")


def _frame_parts(frame: Frame, jpeg_quality: int | None, unchecked: bool) -> tuple[dict[str, Any], Any]:
    src = vars(frame)
    header = dict(src) if unchecked else _fields_frame_header(src)
    header.pop("image", None)
    image = frame.image
    if not isinstance(image, np.ndarray):
        raise _FieldError("image", "a numpy array", type(image).__name__)
    pixels = "mono8" if image.ndim == 2 else "bgr8"
    if not unchecked:
        _check_image(image, header["width"], header["height"],
                     "bgr8" if header["encoding"] == "jpeg" else header["encoding"])
    if jpeg_quality is None and header["encoding"] == "jpeg":
        jpeg_quality = DEFAULT_JPEG_QUALITY
    if jpeg_quality is not None:
        if isinstance(jpeg_quality, bool) or not isinstance(jpeg_quality, int) \
                or not 1 <= jpeg_quality <= 100:
            raise _FieldError("jpeg_quality", "an integer in 1..100", jpeg_quality)
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
        if not ok:
            raise _FieldError("image", "an image OpenCV can JPEG-encode", f"{image.shape} {image.dtype}")
        header["encoding"] = "jpeg"
        header["jpeg_of"] = pixels
        return header, buf.tobytes()
    return header, np.ascontiguousarray(image).reshape(-1).data


def _envelope_head(type_id: int, text: bytes) -> bytes:
    """The prefix (magic, version, type, header length) and the JSON header: all of a payload but its blob."""
    return _PREFIX.pack(MAGIC, WIRE_VERSION, type_id, len(text)) + text


def encode_raw_frame_header(seq: int, stamp_s: float, width: int, height: int, encoding: str,
                            px_per_mm: float, pad_to_bytes: int | None = None) -> bytes:
    """The prefix and JSON header of a raw (mono8/bgr8) Frame: its pixels, appended, make the payload.

    `pad_to_bytes` pads the JSON with trailing spaces (JSON whitespace: every decoder skips it) so that
    prefix and header take that many bytes, or, when they need more, the next multiple of 64: a sender
    that writes pixels into a payload buffer keeps them at one aligned offset (`FramePayload`, which grows
    its buffer when the length it gets back differs). None gives the compact header `encode` writes.

    Raises:
        WireError: a field breaks the Frame contract (names it), or the encoding is not raw.
    """
    try:
        header = _fields_frame_header({"seq": seq, "stamp_s": stamp_s, "width": width, "height": height,
                                       "encoding": encoding, "px_per_mm": px_per_mm})
        if header["encoding"] == "jpeg":
            raise _FieldError("encoding", "a raw encoding ('mono8' or 'bgr8')", encoding)
    except _FieldError as exc:
        raise WireError(f"encode Frame: {exc}") from None
    text = _dumps(header)
    if pad_to_bytes is not None:
        needed = PREFIX_BYTES + len(text)
        size = pad_to_bytes if needed <= pad_to_bytes else -(-needed // 64) * 64
        text = text.ljust(size - PREFIX_BYTES)
    return _envelope_head(MESSAGE_TYPES[Frame], text)


def _check_image(image: np.ndarray, width: int, height: int, encoding: str) -> None:
    expected = (height, width) if encoding == "mono8" else (height, width, 3)
    if image.dtype != np.uint8:
        raise _FieldError("image", "dtype uint8", str(image.dtype))
    if image.shape != expected:
        raise _FieldError("image", f"shape {expected} for {width}x{height} {encoding}", image.shape)


# ---------------------------------------------------------------------------------------------- decode


def decode(payload: bytes | bytearray | memoryview, kind: type[M]) -> M | WireError:
    """Parse a payload expected to hold a `kind` message; never raises for bad input.

    Returns the message, or a WireError whose text names the kind, the field, and expected vs actual.
    """
    name = getattr(kind, "__name__", repr(kind))
    want = MESSAGE_TYPES.get(kind)
    if want is None:
        return WireError(f"decode: {name} is not a wire message (expected one of "
                         f"{[t.__name__ for t in MESSAGE_TYPES]})")
    result = _decode(payload, want)
    if isinstance(result, str):
        return WireError(f"wire {name}: {result}")
    return cast(M, result)


def decode_any(payload: bytes | bytearray | memoryview) -> Message | WireError:
    """Parse a payload of whatever type its envelope says (recorders, inspectors); never raises."""
    result = _decode(payload, None)
    if isinstance(result, str):
        return WireError(f"wire: {result}")
    return cast(Message, result)


def peek_type(payload: bytes | bytearray | memoryview) -> type | WireError:
    """The message class a payload's envelope announces, without parsing the header."""
    try:
        view = memoryview(payload).cast("B")
        if len(view) < PREFIX_BYTES:
            return WireError(f"wire: payload of {len(view)} bytes is shorter than the "
                             f"{PREFIX_BYTES}-byte prefix")
        _, _, type_id, _ = _PREFIX.unpack_from(view)
    except (TypeError, ValueError, struct.error) as exc:
        return WireError(f"wire: not a byte buffer: {exc}")
    found = _TYPE_BY_ID.get(type_id)
    return found if found is not None else WireError(f"wire: unknown message type {type_id}")


def _decode(payload: bytes | bytearray | memoryview, want: int | None) -> object | str:
    """The message, or a string saying what is wrong (decode adds the kind)."""
    try:
        view = memoryview(payload).cast("B")
    except (TypeError, ValueError) as exc:
        return f"payload: expected bytes, got {type(payload).__name__} ({exc})"
    try:
        return _decode_view(view, want)
    except _FieldError as exc:
        return str(exc)
    except Exception as exc:  # the contract: bad input never raises out of decode
        return f"payload does not decode: {type(exc).__name__}: {exc}"


def _decode_view(view: memoryview, want: int | None) -> object | str:
    if len(view) < PREFIX_BYTES:
        return f"payload: expected at least {PREFIX_BYTES} bytes (the prefix), got {len(view)}"
    magic, version, type_id, header_len = _PREFIX.unpack_from(view)
    if magic != MAGIC:
        return f"magic: expected {MAGIC!r}, got {bytes(magic)!r} (not an rvc-bt payload)"
    if version != WIRE_VERSION:
        newer = " (newer than this decoder: upgrade rvc-bt)" if version > WIRE_VERSION else ""
        return f"version: expected {WIRE_VERSION}, got {version}{newer}"
    if want is not None and type_id != want:
        got = _TYPE_BY_ID.get(type_id)
        return (f"message type: expected {_TYPE_BY_ID[want].__name__} ({want}), got "
                f"{got.__name__ if got else 'unknown'} ({type_id})")
    kind = _TYPE_BY_ID.get(type_id)
    if kind is None:
        return f"message type: expected one of {sorted(_TYPE_BY_ID)}, got {type_id}"
    end = PREFIX_BYTES + header_len
    if end > len(view):
        return (f"header: expected {header_len} bytes, only {len(view) - PREFIX_BYTES} follow the prefix "
                "(truncated)")
    parsed = _parse_header(view[PREFIX_BYTES:end], kind is JsonMessage)
    if isinstance(parsed, str):
        return parsed
    header, finite_checked = parsed
    if not isinstance(header, dict):
        return f"header: expected a JSON object, got {type(header).__name__}"
    blob = view[end:]
    if kind is Frame:
        return _decode_frame(header, blob)
    if len(blob):
        return f"payload: expected no bytes after the header for {kind.__name__}, got {len(blob)}"
    fields = _fields_json(header, finite_checked) if kind is JsonMessage else _FIELDS[kind](header)
    if kind is RobotDescription:
        fields["frames"] = ToolFrames(**fields["frames"])
    try:
        return kind(**fields)
    except ValueError as exc:  # RobotDescription's own checks (RobotModelError)
        return f"invalid: {exc}"


def _parse_header(raw: memoryview, json_message: bool) -> tuple[Any, bool] | str:
    """The parsed JSON header and whether it is known to hold no NaN or infinity, or what is wrong.

    orjson reads it when it can (~5× faster than json, and it refuses NaN, infinity and numbers that
    overflow, as `_FINITE_JSON` does); json reads the rest: an integer orjson would turn into a float, and
    what orjson refuses, so that the error names what is wrong or the walk names the number that is not
    finite."""
    if not _LONG_INTEGER.search(raw):
        with contextlib.suppress(orjson.JSONDecodeError):  # json says what is wrong with it, below
            return orjson.loads(raw), True
    try:
        text = bytes(raw).decode("utf-8")
        if json_message:
            with contextlib.suppress(_NonFinite):  # else parsed as it is: _fields_json's walk names the field
                return _FINITE_JSON.decode(text), True
        return json.loads(text), False
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        return f"header: expected a UTF-8 JSON object, got undecodable text ({exc})"


#: JPEG start-of-frame markers (baseline, extended, progressive, lossless, ...): SOF0..SOF15 but DHT (C4),
#: JPG (C8) and DAC (CC), which share the range.
_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def jpeg_size(blob: bytes | memoryview) -> tuple[int, int] | None:
    """(width, height) from a JPEG's start-of-frame segment, without decoding it; None when no such segment
    is found before the scan (not a JPEG, or a damaged one: OpenCV then refuses it)."""
    data = bytes(blob[:65536]) if len(blob) > 65536 else bytes(blob)  # the headers come first
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # standalone markers: no length
            i += 2
            continue
        length = int.from_bytes(data[i + 2:i + 4], "big")
        if marker in _SOF_MARKERS:
            if i + 9 > len(data):
                return None
            return int.from_bytes(data[i + 7:i + 9], "big"), int.from_bytes(data[i + 5:i + 7], "big")
        if marker == 0xDA:  # start of scan: no frame header before it
            return None
        i += 2 + length
    return None


def _decode_frame(header: dict[str, Any], blob: memoryview) -> Frame | str:
    fields = _fields_frame_header(header)
    width, height = fields["width"], fields["height"]
    if fields["encoding"] == "jpeg":
        jpeg_of = _str(header, "jpeg_of", ("mono8", "bgr8"))
        flag = cv2.IMREAD_GRAYSCALE if jpeg_of == "mono8" else cv2.IMREAD_COLOR
        size = jpeg_size(blob)
        if size is not None and size != (width, height):  # refused before decoding: a small blob can be huge
            return (f"field 'image': expected a {width}x{height} JPEG (the header's size), got one of "
                    f"{size[0]}x{size[1]}")
        image = cv2.imdecode(np.frombuffer(blob, dtype=np.uint8), flag) if len(blob) else None
        if image is None:
            return f"field 'image': expected JPEG data, got {len(blob)} bytes OpenCV cannot decode"
        fields["encoding"] = jpeg_of
        image.flags.writeable = False
    else:
        channels = 1 if fields["encoding"] == "mono8" else 3
        expected = width * height * channels
        if len(blob) != expected:
            return (f"field 'image': expected {expected} bytes for {width}x{height} {fields['encoding']}, "
                    f"got {len(blob)}")
        shape = (height, width) if channels == 1 else (height, width, 3)
        image = np.frombuffer(blob, dtype=np.uint8).reshape(shape)
        if not isinstance(blob.obj, bytes):
            image = image.copy()  # a mutable buffer may be reused by its owner: own the pixels
        image.flags.writeable = False  # always read-only, so a zero-copy view is safe to share
    _check_image(image, width, height, fields["encoding"])
    return Frame(image=image, **fields)
