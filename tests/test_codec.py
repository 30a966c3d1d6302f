"""The wire codec (docs/wire.md): round trips for every message type, and malformed payloads as WireError."""

from __future__ import annotations

import collections
import datetime
import enum
import json
import math
import struct
import uuid
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rvc_bt.errors import WireError
from rvc_bt.model.description import RobotDescription, ToolFrames
from rvc_bt.transport import codec
from rvc_bt.transport.codec import (
    MAGIC,
    MESSAGE_TYPES,
    PREFIX_BYTES,
    WIRE_VERSION,
    CameraInfo,
    EStop,
    Frame,
    Goal,
    JsonMessage,
    RobotCommand,
    RobotState,
    decode,
    decode_any,
    encode,
    peek_type,
)

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
positive = st.floats(min_value=1e-6, max_value=1e6, allow_nan=False)
seqs = st.integers(min_value=0, max_value=2**53)
text = st.text(max_size=20)
joints = st.lists(finite, min_size=0, max_size=8)


def _frame(width: int = 64, height: int = 48, encoding: str = "bgr8", seed: int = 0) -> Frame:
    rng = np.random.default_rng(seed)
    shape = (height, width) if encoding == "mono8" else (height, width, 3)
    return Frame(seq=7, stamp_s=1.5, width=width, height=height, encoding=encoding, px_per_mm=136.33,
                 image=rng.integers(0, 256, size=shape, dtype=np.uint8))


def _header(payload: bytes) -> dict:
    _, _, _, n = struct.unpack_from("<4sHHI", payload)
    return json.loads(payload[PREFIX_BYTES:PREFIX_BYTES + n])


def _rebuild(payload: bytes, header: dict | None = None, *, version: int | None = None,
             type_id: int | None = None, magic: bytes | None = None, blob: bytes | None = None) -> bytes:
    """The same payload with one part replaced, to craft malformed input."""
    m, v, t, n = struct.unpack_from("<4sHHI", payload)
    old_blob = payload[PREFIX_BYTES + n:]
    text_bytes = json.dumps(header if header is not None else _header(payload)).encode()
    return (struct.pack("<4sHHI", magic or m, version if version is not None else v,
                        type_id if type_id is not None else t, len(text_bytes))
            + text_bytes + (old_blob if blob is None else blob))


# ------------------------------------------------------------------------------------------ round trips


@settings(max_examples=60, deadline=None)
@given(seq=seqs, stamp=finite, q=joints, mode=st.sampled_from(["ok", "stopped", "estopped"]),
       last=st.integers(min_value=-1, max_value=10**9), rejected=st.integers(min_value=0, max_value=10**9))
def test_robot_state_round_trip(seq: int, stamp: float, q: list[float], mode: str, last: int,
                                rejected: int) -> None:
    msg = RobotState(seq=seq, stamp_s=stamp, q=tuple(q), dq=tuple(reversed(q)), mode=mode,
                     last_command_seq=last, rejected_commands=rejected)
    assert decode(encode(msg), RobotState) == msg


@settings(max_examples=60, deadline=None)
@given(seq=seqs, stamp=finite, deadline=finite, dq=joints, sender=text)
def test_robot_command_round_trip(seq: int, stamp: float, deadline: float, dq: list[float],
                                  sender: str) -> None:
    msg = RobotCommand(seq=seq, stamp_s=stamp, deadline_s=deadline, dq=tuple(dq), sender=sender)
    assert decode(encode(msg), RobotCommand) == msg


@settings(max_examples=40, deadline=None)
@given(w=st.integers(1, 4096), h=st.integers(1, 4096), ppm=positive, fps=positive, name=text)
def test_camera_info_round_trip(w: int, h: int, ppm: float, fps: float, name: str) -> None:
    msg = CameraInfo(width=w, height=h, px_per_mm=ppm, frame_rate_hz=fps, name=name)
    assert decode(encode(msg), CameraInfo) == msg


@settings(max_examples=40, deadline=None)
@given(engaged=st.booleans(), source=text, stamp=finite)
def test_estop_round_trip(engaged: bool, source: str, stamp: float) -> None:
    msg = EStop(engaged=engaged, source=source, stamp_s=stamp)
    assert decode(encode(msg), EStop) == msg


@settings(max_examples=40, deadline=None)
@given(u=finite, v=finite, source=text, stamp=finite)
def test_goal_round_trip(u: float, v: float, source: str, stamp: float) -> None:
    msg = Goal(u_px=u, v_px=v, source=source, stamp_s=stamp)
    assert decode(encode(msg), Goal) == msg


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**53), 2**53) | st.integers(-(2**80), 2**80) | finite | text,
    lambda children: st.lists(children, max_size=4) | st.dictionaries(text, children, max_size=4),
    max_leaves=12,
)


@settings(max_examples=60, deadline=None)
@given(kind=st.text(min_size=1, max_size=12), data=st.dictionaries(text, json_values, max_size=5))
def test_json_message_round_trip(kind: str, data: dict) -> None:
    msg = JsonMessage(kind=kind, data=data)
    assert decode(encode(msg), JsonMessage) == msg


@settings(max_examples=100, deadline=None)
@given(data=json_values, ascii_only=st.booleans())
def test_a_header_reads_the_same_whichever_parser_reads_it(data: object, ascii_only: bool) -> None:
    """orjson reads most headers and json the rest (long integers, what orjson refuses): same values."""
    raw = json.dumps(data, ensure_ascii=ascii_only).encode()
    parsed = codec._parse_header(memoryview(raw), json_message=True)
    assert parsed == (json.loads(raw), True)
    assert isinstance(parsed, tuple) and _same_types(parsed[0], json.loads(raw))


def _same_types(a: object, b: object) -> bool:
    """Equal values of the same types all the way down (1 == 1.0 would hide an integer read as a float)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        assert isinstance(b, dict)
        return a.keys() == b.keys() and all(_same_types(a[k], b[k]) for k in a)
    if isinstance(a, list):
        assert isinstance(b, list)
        return len(a) == len(b) and all(_same_types(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def test_integers_beyond_64_bits_and_non_string_keys_go_as_json_writes_them() -> None:
    """What orjson refuses to write or would read differently takes json's path both ways."""
    msg = JsonMessage("x", {"n": 2**70, "m": -(2**64), "keys": {1: "a", 2.5: "b"}})
    decoded = decode(encode(msg), JsonMessage)
    assert isinstance(decoded, JsonMessage)
    assert decoded.data == {"n": 2**70, "m": -(2**64), "keys": {"1": "a", "2.5": "b"}}
    assert type(decoded.data["n"]) is int


@dataclass
class _Point:
    x: float


class _Colour(enum.Enum):
    RED = 1


@pytest.mark.parametrize("value", [_Point(math.nan), _Point(1.0), _Colour.RED, datetime.datetime(2026, 1, 1),
                                   uuid.UUID(int=5)], ids=["dataclass-nan", "dataclass", "enum", "datetime", "uuid"])
def test_json_message_data_json_cannot_write_is_refused_not_written_by_orjson(value: object) -> None:
    """orjson writes dataclasses, Enums, datetimes and UUIDs (a NaN in them as null): encode refuses them
    by name, as json always did."""
    with pytest.raises(WireError, match="not JSON-serializable"):
        encode(JsonMessage("x", {"nested": [1.0, {"v": value}]}))


def test_json_message_with_subclassed_containers_and_floats_goes_as_json_writes_it() -> None:
    data = {"o": collections.OrderedDict(b=np.float64(2.5)), "t": (1.0, 2)}
    decoded = decode(encode(JsonMessage("x", data)), JsonMessage)
    assert isinstance(decoded, JsonMessage) and decoded.data == {"o": {"b": 2.5}, "t": [1.0, 2]}
    with pytest.raises(WireError, match=r"data\.o\.b"):
        encode(JsonMessage("x", {"o": collections.OrderedDict(b=math.inf)}))


def test_finite_values_whose_sum_overflows_are_accepted() -> None:
    """Every term finite though their sum is not (the fast finite check falls back to the exact one)."""
    state = RobotState(seq=1, stamp_s=0.0, q=(1.5e308, 1.5e308), dq=(-1.5e308, -1.5e308), mode="ok",
                       last_command_seq=0, rejected_commands=0)
    assert decode(encode(state), RobotState) == state


def test_robot_description_round_trip(robot_description: RobotDescription) -> None:
    decoded = decode(encode(robot_description), RobotDescription)
    assert decoded == robot_description
    assert isinstance(decoded, RobotDescription) and isinstance(decoded.frames, ToolFrames)


@pytest.mark.parametrize("encoding", ["mono8", "bgr8"])
@pytest.mark.parametrize("size", [(1, 1), (64, 48), (640, 480)], ids=["1x1", "64x48", "640x480"])
def test_raw_frame_round_trip_is_exact(encoding: str, size: tuple[int, int]) -> None:
    frame = _frame(*size, encoding=encoding)
    decoded = decode(encode(frame), Frame)
    assert isinstance(decoded, Frame)
    assert decoded == frame
    assert decoded.image.flags.c_contiguous and decoded.image.dtype == np.uint8
    assert not decoded.image.flags.writeable, "decoded images are read-only views"


def test_raw_frame_from_mutable_buffer_owns_its_pixels() -> None:
    frame = _frame()
    buf = bytearray(encode(frame))
    decoded = decode(buf, Frame)
    assert isinstance(decoded, Frame)
    buf[-1] ^= 0xFF  # the sender reuses its buffer: the decoded frame must not change
    assert decoded == frame


def test_non_contiguous_image_is_sent_correctly() -> None:
    big = np.arange(48 * 128 * 3, dtype=np.uint8).reshape(48, 128, 3)
    view = big[:, ::2, :]  # not C-contiguous
    frame = Frame(seq=0, stamp_s=0.0, width=64, height=48, encoding="bgr8", px_per_mm=1.0, image=view)
    decoded = decode(encode(frame), Frame)
    assert isinstance(decoded, Frame)
    assert np.array_equal(decoded.image, view)


@pytest.mark.parametrize("encoding", ["mono8", "bgr8"])
def test_jpeg_frame_round_trip_is_close_and_smaller(encoding: str) -> None:
    # A smooth image (JPEG's good case); noise would not compress and would not be close.
    yy, xx = np.mgrid[0:480, 0:640]
    grey = ((xx + yy) % 256).astype(np.uint8)
    image = grey if encoding == "mono8" else np.dstack([grey, grey // 2, 255 - grey])
    frame = Frame(seq=3, stamp_s=0.1, width=640, height=480, encoding=encoding, px_per_mm=136.33,
                  image=np.ascontiguousarray(image))
    payload = encode(frame, jpeg_quality=90)
    assert len(payload) < image.nbytes / 4
    decoded = decode(payload, Frame)
    assert isinstance(decoded, Frame)
    assert decoded.encoding == encoding and decoded.image.shape == image.shape
    assert np.mean(np.abs(decoded.image.astype(int) - image.astype(int))) < 4.0
    assert _header(payload)["encoding"] == "jpeg"


def test_frame_with_jpeg_encoding_is_compressed_by_default() -> None:
    frame = _frame(encoding="bgr8")
    jpeg_frame = Frame(**{**vars(frame), "encoding": "jpeg"})
    payload = encode(jpeg_frame)
    assert _header(payload)["encoding"] == "jpeg"
    decoded = decode(payload, Frame)
    assert isinstance(decoded, Frame) and decoded.encoding == "bgr8"


def test_envelope_layout_matches_docs() -> None:
    payload = encode(EStop(engaged=True, source="pedal", stamp_s=2.0))
    magic, version, type_id, n = struct.unpack_from("<4sHHI", payload)
    assert (magic, version, type_id) == (MAGIC, WIRE_VERSION, MESSAGE_TYPES[EStop])
    assert n == len(payload) - PREFIX_BYTES
    assert _header(payload) == {"engaged": True, "source": "pedal", "stamp_s": 2.0}


def test_decode_any_and_peek_type_follow_the_envelope() -> None:
    msg = Goal(u_px=1.0, v_px=2.0, source="console", stamp_s=0.0)
    assert decode_any(encode(msg)) == msg
    assert peek_type(encode(msg)) is Goal
    assert isinstance(peek_type(b"RVC"), WireError)


def test_numpy_values_are_accepted_when_encoding() -> None:
    q = np.array([0.1, 0.2, 0.3])
    msg = RobotState(seq=np.int64(4), stamp_s=np.float64(1.0), q=tuple(q), dq=q, mode="ok")  # type: ignore[arg-type]
    decoded = decode(encode(msg), RobotState)
    assert isinstance(decoded, RobotState)
    assert decoded.q == (0.1, 0.2, 0.3) and decoded.dq == (0.1, 0.2, 0.3) and decoded.seq == 4


# ------------------------------------------------------------------------------------------ malformed input

_STATE = RobotState(seq=1, stamp_s=0.5, q=(0.0, 0.1), dq=(0.0, 0.0), mode="ok")
_STATE_PAYLOAD = encode(_STATE)
_FRAME_PAYLOAD = encode(_frame())
_JPEG_PAYLOAD = encode(_frame(), jpeg_quality=80)


def _with(payload: bytes, **changes: object) -> bytes:
    header = _header(payload)
    header.update(changes)
    return _rebuild(payload, header)


def _without(payload: bytes, key: str) -> bytes:
    header = _header(payload)
    del header[key]
    return _rebuild(payload, header)


MALFORMED: list[tuple[str, bytes, type, list[str]]] = [
    ("empty", b"", RobotState, ["RobotState", "at least 12 bytes", "got 0"]),
    ("truncated-prefix", _STATE_PAYLOAD[:5], RobotState, ["at least 12 bytes", "got 5"]),
    ("truncated-header", _STATE_PAYLOAD[:-3], RobotState, ["header", "truncated"]),
    ("garbage", bytes(range(256)) * 4, RobotState, ["magic", "not an rvc-bt payload"]),
    ("wrong-magic", _rebuild(_STATE_PAYLOAD, magic=b"ROS2"), RobotState, ["magic", "b'RVCW'", "b'ROS2'"]),
    ("newer-version", _rebuild(_STATE_PAYLOAD, version=WIRE_VERSION + 1), RobotState,
     ["version", f"expected {WIRE_VERSION}", f"got {WIRE_VERSION + 1}", "newer"]),
    ("version-zero", _rebuild(_STATE_PAYLOAD, version=0), RobotState, ["version", "got 0"]),
    ("wrong-type", encode(EStop(True, "x", 0.0)), RobotState,
     ["message type", "expected RobotState (3)", "got EStop (6)"]),
    ("unknown-type", _rebuild(_STATE_PAYLOAD, type_id=999), RobotState, ["message type", "unknown (999)"]),
    ("header-not-json", _STATE_PAYLOAD[:PREFIX_BYTES] + b"{not json" + b" " * 200, RobotState,
     ["header", "JSON"]),
    ("header-not-object", _rebuild(_STATE_PAYLOAD, [1, 2, 3]), RobotState,  # type: ignore[arg-type]
     ["header", "JSON object", "list"]),
    ("missing-field", _without(_STATE_PAYLOAD, "q"), RobotState, ["'q'", "missing"]),
    ("nan-in-q", _with(_STATE_PAYLOAD, q=[float("nan"), 0.0]), RobotState, ["'q'", "finite", "nan"]),
    ("opposite-infinities-in-dq", _with(_STATE_PAYLOAD, dq=[float("inf"), float("-inf")]), RobotState,
     ["'dq'", "finite", "inf"]),
    ("inf-stamp", _with(_STATE_PAYLOAD, stamp_s=float("inf")), RobotState, ["'stamp_s'", "finite", "inf"]),
    ("string-for-number", _with(_STATE_PAYLOAD, seq="one"), RobotState, ["'seq'", "integer", "'one'"]),
    ("bool-for-int", _with(_STATE_PAYLOAD, seq=True), RobotState, ["'seq'", "integer", "True"]),
    ("negative-seq", _with(_STATE_PAYLOAD, seq=-4), RobotState, ["'seq'", ">= 0", "-4"]),
    ("dq-length", _with(_STATE_PAYLOAD, dq=[0.0]), RobotState, ["'dq'", "2 numbers", "[0.0]"]),
    ("bad-mode", _with(_STATE_PAYLOAD, mode="flying"), RobotState, ["'mode'", "'estopped'", "'flying'"]),
    ("trailing-bytes", _STATE_PAYLOAD + b"xx", RobotState, ["no bytes after the header", "got 2"]),
    ("frame-short-image", _FRAME_PAYLOAD[:-10], Frame, ["'image'", "expected 9216 bytes", "got 9206"]),
    ("frame-size-mismatch", _with(_FRAME_PAYLOAD, width=65), Frame, ["'image'", "65x48", "got 9216"]),
    ("frame-bad-encoding", _with(_FRAME_PAYLOAD, encoding="rgb16"), Frame, ["'encoding'", "'rgb16'"]),
    ("frame-zero-px-per-mm", _with(_FRAME_PAYLOAD, px_per_mm=0.0), Frame, ["'px_per_mm'", "positive"]),
    ("frame-bad-jpeg", _rebuild(_JPEG_PAYLOAD, blob=b"\xff\xd8garbage"), Frame, ["'image'", "JPEG"]),
    ("frame-jpeg-size-mismatch", _with(_JPEG_PAYLOAD, height=50), Frame, ["'image'", "64x50 JPEG", "64x48"]),
    # a small blob that decodes huge is refused from its own size field, before decoding (review, session 17)
    ("frame-jpeg-bomb", _rebuild(_JPEG_PAYLOAD, blob=cv2.imencode(".jpg", np.zeros((4000, 4000), np.uint8),
                                                                  [cv2.IMWRITE_JPEG_QUALITY, 10])[1].tobytes()),
     Frame, ["'image'", "expected a 64x48 JPEG", "4000x4000"]),
    ("description-short-trocar", _with(encode(RobotDescription("<robot/>", (0.0, 0.0, 0.0))), trocar_m=[1.0]),
     RobotDescription, ["RobotDescription", "'trocar_m'", "3 numbers"]),
    ("json-data-not-object", _with(encode(JsonMessage("truth", {})), data=[1]), JsonMessage,
     ["'data'", "JSON object"]),
    ("json-nan-inside",
     _with(encode(JsonMessage("truth", {"a": {"b": [1]}})), data={"a": {"b": [float("nan")]}}),
     JsonMessage, ["data.a.b[0]", "finite"]),
]


@pytest.mark.parametrize(("payload", "kind", "words"), [m[1:] for m in MALFORMED],
                         ids=[m[0] for m in MALFORMED])
def test_malformed_payload_is_a_wire_error_naming_the_problem(payload: bytes, kind: type,
                                                              words: list[str]) -> None:
    result = decode(payload, kind)
    assert isinstance(result, WireError), f"decoded {result!r}"
    message = str(result)
    assert kind.__name__ in message
    for word in words:
        assert word in message, f"{word!r} not in {message!r}"


def _json_text_payload(text: str) -> bytes:
    """A JsonMessage payload whose header is exactly `text` (to write literals json.dumps never writes)."""
    m, v, t, _ = struct.unpack_from("<4sHHI", encode(JsonMessage("truth", {})))
    return struct.pack("<4sHHI", m, v, t, len(text.encode())) + text.encode()


@pytest.mark.parametrize(("literal", "path"), [
    ('{"kind":"truth","data":{"a":[1.0,{"b":-Infinity}]}}', "data.a[1].b"),
    ('{"kind":"truth","data":{"x":NaN}}', "data.x"),
    ('{"kind":"truth","data":{"tip":[0.1,1e999]}}', "data.tip[1]"),  # overflows to inf when parsed
    ('{"kind":"truth","data":{"big":1' + "0" * 320 + '.5}}', "data.big"),  # so does a long mantissa
    ('{"kind":"truth","data":{"deep":{"er":[[2E+400]]}}}', "data.deep.er[0][0]"),
])
def test_json_message_with_a_non_finite_number_anywhere_is_refused_naming_its_path(literal: str, path: str) -> None:
    result = decode(_json_text_payload(literal), JsonMessage)
    assert isinstance(result, WireError), f"decoded {result!r}"
    assert path in str(result) and "finite" in str(result)


@pytest.mark.parametrize("text", [
    '{"kind":"log","data":{"msg":"NaN or Infinity seen in 1e999 places"}}',  # only inside strings
    '{"kind":"truth","data":{"small":1e-300,"edge":1.7976931348623157e308,"n":' + "9" * 400 + '}}',
])
def test_json_message_with_only_finite_numbers_decodes(text: str) -> None:
    result = decode(_json_text_payload(text), JsonMessage)
    assert isinstance(result, JsonMessage), str(result)
    assert result.data == json.loads(text)["data"]


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=256))
def test_random_bytes_never_raise(payload: bytes) -> None:
    for kind in (RobotState, Frame, JsonMessage, RobotDescription):
        assert isinstance(decode(payload, kind), WireError)


@settings(max_examples=200, deadline=None)
@given(cut=st.integers(min_value=0, max_value=len(_STATE_PAYLOAD) - 1), flip=st.integers(0, 255))
def test_corrupted_state_never_raises(cut: int, flip: int) -> None:
    corrupted = bytearray(_STATE_PAYLOAD)
    corrupted[cut] ^= flip
    result = decode(bytes(corrupted), RobotState)
    assert isinstance(result, RobotState | WireError)
    assert isinstance(decode(_STATE_PAYLOAD[:cut], RobotState), WireError)


def test_decode_rejects_a_non_message_kind() -> None:
    result = decode(_STATE_PAYLOAD, dict)
    assert isinstance(result, WireError) and "dict is not a wire message" in str(result)


# ------------------------------------------------------------------------------------------ encode errors


@pytest.mark.parametrize(("message", "words"), [
    (RobotCommand(seq=0, stamp_s=0.0, deadline_s=1.0, dq=(math.nan,)), ["RobotCommand", "'dq'", "finite"]),
    (RobotState(seq=0, stamp_s=0.0, q=(0.0,), dq=(), mode="ok"), ["RobotState", "'dq'", "1 numbers"]),
    (Frame(seq=0, stamp_s=0.0, width=10, height=10, encoding="bgr8", px_per_mm=1.0,
           image=np.zeros((10, 10), np.uint8)), ["Frame", "'image'", "(10, 10, 3)"]),
    (Frame(seq=0, stamp_s=0.0, width=4, height=4, encoding="mono8", px_per_mm=1.0,
           image=np.zeros((4, 4), np.float32)), ["Frame", "'image'", "uint8", "float32"]),
    (JsonMessage("x", {"a": math.inf}), ["JsonMessage", "data.a"]),
    (JsonMessage("x", {"a": [1.0, {"b": np.float64("nan")}]}), ["JsonMessage", "data.a[1].b", "finite"]),
    (JsonMessage("x", {"a": [(2.0, -math.inf)]}), ["JsonMessage", "data.a[0][1]", "finite"]),
    (JsonMessage("x", {"a": object()}), ["JsonMessage", "JSON-serializable"]),
    ("a string", ["str is not a wire message"]),
], ids=["nan-command", "dq-length", "frame-shape", "frame-dtype", "json-inf", "json-nested-numpy-nan",
        "json-nested-tuple-inf", "json-object", "not-a-message"])
def test_encode_refuses_an_invalid_message(message: object, words: list[str]) -> None:
    with pytest.raises(WireError) as err:
        encode(message)
    for word in words:
        assert word in str(err.value)


def test_jpeg_quality_only_for_frames_and_in_range() -> None:
    with pytest.raises(WireError, match="Frame only"):
        encode(_STATE, jpeg_quality=80)
    with pytest.raises(WireError, match=r"1\.\.100"):
        encode(_frame(), jpeg_quality=0)


def test_unchecked_encode_crafts_payloads_a_decoder_rejects() -> None:
    bad = RobotCommand(seq=3, stamp_s=0.0, deadline_s=0.1, dq=(math.nan, 0.0))
    result = decode(encode(bad, unchecked=True), RobotCommand)
    assert isinstance(result, WireError) and "'dq'" in str(result)


# ------------------------------------------------------------------------------------------ speed


@pytest.mark.parametrize("field", ["dq", "stamp_s"])
def test_an_integer_too_large_for_a_float_is_a_named_field_error(field: str) -> None:
    # it raised OverflowError from encode, and decoded to an error that named no field (review, session 17)
    huge = 10**400
    values = {"seq": 1, "stamp_s": 0.0, "deadline_s": 1.0, "dq": (1.0,), "sender": "x"}
    values[field] = (huge,) if field == "dq" else huge
    message = RobotCommand(**values)  # type: ignore[arg-type]
    with pytest.raises(WireError, match=f"field '{field}': expected"):
        encode(message)
    decoded = decode(encode(message, unchecked=True), RobotCommand)
    assert isinstance(decoded, WireError) and f"field '{field}': expected" in str(decoded), decoded


def test_bench_frame_640x480_bgr_encode_decode(benchmark: Any) -> None:
    """Budget: well under 1 ms (timed by `make bench-micro`; here it runs once and checks the round trip)."""
    frame = _frame(640, 480, "bgr8")
    decoded = benchmark(lambda: decode(encode(frame), Frame))
    assert isinstance(decoded, Frame)
    np.testing.assert_array_equal(decoded.image, frame.image)
