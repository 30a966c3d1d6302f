"""Temporal windows and tip crops for the puncture network: the 7 Hz stride inside a window, a new window every frame.

The paper subsampled its 30 Hz video to 7 Hz so that subtle punctures stand out against the previous
frames. We keep that stride *inside* a window (frames t, t−4, t−8, … at 30 Hz ≈ 7.5 Hz) but start a new
window on every 30 Hz frame, so the detection delay is one frame, not one 7 Hz period. Frames before the
first one are padded with the first frame, identically in training and at inference.

`crop_gray` cuts the grayscale crop around a (tracked or true) tip pixel that both the dataset and the
detector feed to the network. Not the place for the network itself (model.py) or the decision (detector.py).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from rvc_bt.errors import UsageError

CAMERA_RATE_HZ = 30.0


@dataclass(frozen=True)
class WindowSpec:
    """A window of `length` frames, `stride` camera frames apart (stride 4 at 30 Hz ≈ the paper's 7 Hz)."""

    length: int = 5
    stride: int = 4

    def __post_init__(self) -> None:
        if self.length < 1 or self.stride < 1:
            raise UsageError(f"WindowSpec: length and stride must be >= 1, got length={self.length} "
                             f"stride={self.stride}")

    @property
    def span_frames(self) -> int:
        """Camera frames from the oldest to the newest frame of a window (exclusive of the newest)."""
        return (self.length - 1) * self.stride

    @property
    def rate_hz(self) -> float:
        """Sampling rate inside a window at the 30 Hz camera rate."""
        return CAMERA_RATE_HZ / self.stride

    def indices(self, end: int) -> NDArray[np.int64]:
        """Frame indices of the window that ends at frame `end`, oldest first, clamped at frame 0."""
        offsets = np.arange(-self.span_frames, 1, self.stride, dtype=np.int64)
        return np.maximum(end + offsets, 0)


class WindowBuffer:
    """Ring buffer of per-frame items (crops or features) that yields the newest window on every push."""

    def __init__(self, spec: WindowSpec) -> None:
        self.spec = spec
        self._items: deque[object] = deque(maxlen=spec.span_frames + 1)
        self.frames_seen = 0

    def push(self, item: object) -> list[object]:
        """Add the newest frame's item; return the window ending at it (oldest first, padded at the start)."""
        self._items.append(item)
        self.frames_seen += 1
        items = list(self._items)
        newest = len(items) - 1
        return [items[i] for i in self.spec.indices(newest)]

    def reset(self) -> None:
        """Forget every frame (a new insertion starts)."""
        self._items.clear()
        self.frames_seen = 0


def to_gray(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """(H, W, 3) BGR or (H, W) gray uint8 → (H, W) gray uint8."""
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] == 3:
        return np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), np.uint8)
    raise UsageError(f"to_gray: expected an (H, W) or (H, W, 3) uint8 image, got shape {image.shape}")


def crop_gray(image: NDArray[np.uint8], centre_px: tuple[float, float], size_px: int) -> NDArray[np.uint8]:
    """Sub-pixel (size, size) grayscale crop centred on `centre_px` = (u, v); borders replicate the edge."""
    if size_px < 8:
        raise UsageError(f"crop_gray: size_px must be >= 8, got {size_px}")
    u, v = float(centre_px[0]), float(centre_px[1])
    if not (np.isfinite(u) and np.isfinite(v)):
        raise UsageError(f"crop_gray: centre must be finite pixels, got {centre_px!r}")
    gray = to_gray(image)
    return np.asarray(cv2.getRectSubPix(gray, (size_px, size_px), (u, v)), np.uint8)
