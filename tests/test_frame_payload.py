"""FramePayload: a raw frame's wire payload with the pixels drawn into it decodes to the Frame `encode`
would have sent, keeps its pixels at one aligned offset, and refuses what the Frame contract refuses."""

from __future__ import annotations

import numpy as np
import pytest

from rvc_bt.errors import WireError
from rvc_bt.transport.codec import PREFIX_BYTES, Frame, decode, encode, encode_raw_frame_header
from rvc_bt.transport.frame_payload import HEADER_BYTES, FramePayload


def _pixels(seed: int, shape: tuple[int, ...]) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, shape, dtype=np.uint8)


@pytest.mark.parametrize("encoding, shape", [("bgr8", (48, 64, 3)), ("mono8", (48, 64))])
def test_a_drawn_payload_decodes_to_the_frame_encode_sends(encoding: str, shape: tuple[int, ...]) -> None:
    slot = FramePayload(64, 48, encoding)
    image = slot.start(7, 0.23333333333333334, 136.33)
    image[...] = _pixels(1, shape)
    decoded = decode(bytes(slot.payload), Frame)
    expected = Frame(seq=7, stamp_s=0.23333333333333334, width=64, height=48, encoding=encoding,
                     px_per_mm=136.33, image=_pixels(1, shape))
    assert isinstance(decoded, Frame), decoded
    assert decoded == expected and slot.frame() == expected
    assert decode(encode(slot.frame()), Frame) == decoded  # the compact path agrees


def test_the_pixels_keep_one_aligned_offset_and_the_header_is_padded_json() -> None:
    slot = FramePayload(64, 48)
    lengths = set()
    for seq, stamp in ((0, 0.0), (1, 0.03333333333333333), (123456, 4115.2)):
        image = slot.start(seq, stamp, 136.33)
        assert image.ctypes.data - np.frombuffer(slot.payload, np.uint8).ctypes.data == HEADER_BYTES
        assert HEADER_BYTES % 64 == 0 and len(slot.payload) == HEADER_BYTES + 64 * 48 * 3
        compact = encode_raw_frame_header(seq, stamp, 64, 48, "bgr8", 136.33)
        padded = bytes(slot.payload[:HEADER_BYTES])
        assert int.from_bytes(padded[8:12], "little") == HEADER_BYTES - PREFIX_BYTES  # the header's length
        assert padded[PREFIX_BYTES:].rstrip(b" ") == compact[PREFIX_BYTES:]  # the same JSON, then spaces
        lengths.add(len(compact))
    assert len(lengths) == 3  # the compact header's length varied; the pixels did not move


def test_a_new_start_overwrites_the_image_in_place() -> None:
    slot = FramePayload(8, 4)
    first = slot.start(0, 0.0, 100.0)
    first[...] = 9
    second = slot.start(1, 0.1, 100.0)
    assert second is first and int(second.max()) == 9  # same buffer: the caller draws every pixel
    second[...] = 3
    frame = decode(bytes(slot.payload), Frame)
    assert isinstance(frame, Frame) and frame.seq == 1 and int(frame.image.max()) == 3


@pytest.mark.parametrize("seq, stamp_s, px_per_mm, field", [
    (-1, 0.0, 100.0, "seq"), (1, float("nan"), 100.0, "stamp_s"), (1, 0.0, 0.0, "px_per_mm"),
    (True, 0.0, 100.0, "seq")])
def test_a_bad_header_field_is_refused_by_name(seq: int, stamp_s: float, px_per_mm: float, field: str) -> None:
    slot = FramePayload(8, 4)
    with pytest.raises(WireError) as err:
        slot.start(seq, stamp_s, px_per_mm)
    assert f"'{field}'" in str(err.value) and "Frame" in str(err.value)


def test_a_header_longer_than_the_room_grows_the_buffer() -> None:
    slot = FramePayload(8, 4)
    big_seq = 10 ** 300  # a 301-digit integer: more than HEADER_BYTES of JSON
    image = slot.start(big_seq, 0.5, 100.0)
    image[...] = 5
    frame = decode(bytes(slot.payload), Frame)
    assert isinstance(frame, Frame) and frame.seq == big_seq and int(frame.image.min()) == 5
    offset = image.ctypes.data - np.frombuffer(slot.payload, np.uint8).ctypes.data
    assert offset > HEADER_BYTES and offset % 64 == 0


def test_what_is_not_a_raw_frame_is_refused() -> None:
    with pytest.raises(WireError, match="'mono8' or 'bgr8'"):
        FramePayload(8, 4, "jpeg")
    with pytest.raises(WireError, match="no frame started"):
        FramePayload(8, 4).frame()
    with pytest.raises(WireError, match="'encoding'"):
        encode_raw_frame_header(0, 0.0, 8, 4, "jpeg", 100.0)



def test_a_padded_header_takes_the_size_asked_or_the_next_64_byte_block_it_fits() -> None:
    compact = encode_raw_frame_header(3, 0.1, 8, 4, "bgr8", 100.0)
    assert len(encode_raw_frame_header(3, 0.1, 8, 4, "bgr8", 100.0, pad_to_bytes=200)) == 200
    short = encode_raw_frame_header(3, 0.1, 8, 4, "bgr8", 100.0, pad_to_bytes=20)  # less than it needs
    assert len(short) == -(-len(compact) // 64) * 64 and len(short) >= len(compact)
    assert short[PREFIX_BYTES:].rstrip(b" ") == compact[PREFIX_BYTES:]
    assert int.from_bytes(short[8:12], "little") == len(short) - PREFIX_BYTES
