"""The sensor pass (`NoiseBank.expose`): into a caller's buffer it writes exactly what it returns alone,
and a buffer it cannot write into is refused rather than silently replaced."""

from __future__ import annotations

import numpy as np
import pytest

from rvc_bt.errors import UsageError
from sim.noise import NoiseBank


@pytest.fixture(scope="module")
def bank() -> NoiseBank:
    return NoiseBank.build(48, 64, 3.0, key=5)


def test_exposing_into_a_buffer_writes_what_exposing_alone_returns(bank: NoiseBank) -> None:
    lit = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    backing = bytearray(100 + lit.nbytes)  # like a payload: the image after a header
    out = np.frombuffer(backing, np.uint8, lit.nbytes, 100).reshape(lit.shape)
    for frame_index in (0, 1, 17):
        alone = bank.expose(lit, 1.04, frame_index)
        assert bank.expose(lit, 1.04, frame_index, out=out) is out
        assert np.array_equal(out, alone) and bytes(backing[100:]) == alone.tobytes()
    assert not np.array_equal(bank.expose(lit, 1.04, 0), bank.expose(lit, 1.04, 1))  # fresh noise a frame


@pytest.mark.parametrize("make", [
    lambda: np.zeros((48, 64), np.uint8),  # wrong shape
    lambda: np.zeros((48, 64, 3), np.float32),  # wrong dtype
    lambda: np.zeros((48, 128, 3), np.uint8)[:, ::2],  # not contiguous
    lambda: np.frombuffer(bytes(48 * 64 * 3), np.uint8).reshape(48, 64, 3),  # read-only
])
def test_a_buffer_that_cannot_take_the_frame_is_refused(bank: NoiseBank, make) -> None:  # type: ignore[no-untyped-def]
    lit = np.zeros((48, 64, 3), np.uint8)
    with pytest.raises(UsageError, match="expose: out must be"):
        bank.expose(lit, 1.0, 0, out=make())
