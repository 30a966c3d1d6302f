"""Pixel helpers the tip tracker shares: the needle-contrast channel and a straightened strip along a line.

The needle is grey metal over a red fundus: it is bright in the blue channel, where the fundus, veins and
the needle's shadow are all dark. Sampling a strip along the needle axis turns the 2-D search into 1-D
profiles (along and across the needle).
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from rvc_bt.perception.tip_kernels import strip_maps

FloatImage = NDArray[np.float32]


def needle_channel(image_bgr: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """The contrast channel (blue) of a BGR8 image, as a contiguous uint8 view-copy; grey images pass through."""
    if image_bgr.ndim == 2:
        return np.ascontiguousarray(image_bgr)
    return np.asarray(cv2.extractChannel(image_bgr, 0), dtype=np.uint8)  # SIMD: ~20x a strided copy


def sample_strip(channel: FloatImage, origin_px: NDArray[np.float64], axis: NDArray[np.float64],
                 s_px: NDArray[np.float32], t_px: NDArray[np.float32]) -> FloatImage:
    """Bilinear samples P[t, s] at origin + s·axis + t·normal (normal = axis turned +90° in the image).

    Outside the image the border pixel repeats, so a strip may reach past an edge without failing.
    """
    map_x, map_y = strip_maps(np.asarray(origin_px, np.float64), np.asarray(axis, np.float64),
                              np.asarray(s_px, np.float32), np.asarray(t_px, np.float32))
    out = cv2.remap(channel, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return np.asarray(out, dtype=np.float32)
