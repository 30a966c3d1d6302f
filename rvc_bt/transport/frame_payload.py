"""A raw frame's wire payload that a sender draws its pixels into, so that encoding it copies nothing.

The simulator writes each frame's sensor pass straight into one of these and puts the payload as it is:
the 0.9 MB copy `encode` makes of a 640×480 BGR image (~0.1 ms a frame, docs/sim.md) is gone. The JSON
header is padded with spaces (valid JSON, docs/wire.md) to a fixed size, so the pixels keep one 64-byte
aligned offset from frame to frame. Decoders see an ordinary Frame.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from rvc_bt.errors import WireError
from rvc_bt.transport.codec import Frame, encode_raw_frame_header

HEADER_BYTES = 256  # prefix + padded JSON: a sim frame's header is ~100 bytes


class FramePayload:
    """One reusable payload buffer for raw frames of one size and encoding.

    `start(seq, stamp_s, px_per_mm)` writes the header and returns the writable image view; once the
    pixels are in it, `payload` is the complete wire payload and `frame()` the Frame it decodes to (its
    image is that view: the next `start` overwrites it, so keep the Frame only until then).
    """

    def __init__(self, width_px: int, height_px: int, encoding: str = "bgr8") -> None:
        if encoding not in ("mono8", "bgr8"):
            raise WireError(f"FramePayload: encoding must be 'mono8' or 'bgr8', got {encoding!r}")
        self.width_px, self.height_px, self.encoding = int(width_px), int(height_px), encoding
        self._shape: tuple[int, ...] = (self.height_px, self.width_px) if encoding == "mono8" \
            else (self.height_px, self.width_px, 3)
        self._pixels = int(np.prod(self._shape))
        self._header_bytes = HEADER_BYTES
        self._allocate()
        self._stamp: tuple[int, float, float] | None = None

    def _allocate(self) -> None:
        self.payload = bytearray(self._header_bytes + self._pixels)
        self.image: NDArray[np.uint8] = np.frombuffer(self.payload, np.uint8, self._pixels,
                                                      self._header_bytes).reshape(self._shape)

    def start(self, seq: int, stamp_s: float, px_per_mm: float) -> NDArray[np.uint8]:
        """Write the header of frame `seq` and return the image view its pixels go into.

        Raises:
            WireError: a header field breaks the Frame contract (names the field).
        """
        header = encode_raw_frame_header(seq, stamp_s, self.width_px, self.height_px, self.encoding, px_per_mm,
                                         pad_to_bytes=self._header_bytes)
        if len(header) != self._header_bytes:  # longer than the room reserved: a new buffer, 64-byte aligned
            self._header_bytes = len(header)
            self._allocate()
        self.payload[:self._header_bytes] = header
        self._stamp = (int(seq), float(stamp_s), float(px_per_mm))
        return self.image

    def frame(self) -> Frame:
        """The Frame this payload holds (image: the live view); `start` must have been called."""
        if self._stamp is None:
            raise WireError("FramePayload.frame: no frame started (call start first)")
        seq, stamp_s, px_per_mm = self._stamp
        return Frame(seq=seq, stamp_s=stamp_s, width=self.width_px, height=self.height_px,
                     encoding=self.encoding, px_per_mm=px_per_mm, image=self.image)
