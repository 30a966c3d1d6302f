"""When a lockstep frame is due, and waiting for the frame of a stamp: one rule for every client.

The simulator renders a frame on every step whose stamp is a multiple of the frame period, and publishes
it right after that step's state (docs/sim.md), so a client holding the state waits for its frame by stamp.
"""

from __future__ import annotations

from rvc_bt.transport.bus import TypedSubscriber
from rvc_bt.transport.codec import Frame

_PHASE_TOLERANCE = 1e-6  # of a frame period: stamps are sums of control periods, never exact multiples


def frame_due(stamp_s: float, frame_rate_hz: float) -> bool:
    """True when a frame belongs to the step stamped `stamp_s` (a whole number of frame periods)."""
    phase = stamp_s * frame_rate_hz
    return abs(phase - round(phase)) < _PHASE_TOLERANCE


def wait_frame_stamped(frames: TypedSubscriber[Frame], min_stamp_s: float, timeout_s: float) -> Frame | None:
    """Block until a frame stamped at or after `min_stamp_s` is in (the latest may already be); None on timeout."""
    return frames.wait_for(lambda f: f.stamp_s >= min_stamp_s - 1e-9, timeout_s)
