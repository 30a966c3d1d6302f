"""Step through a recorded trial and republish it: frames, robot states and tree snapshots on their keys.

The camera info queryable answers from the recorded frames (size, px/mm, frame rate). Like
drivers/replay_video.py, messages go out on an absolute schedule (recorded time / speed from the
start), so a slow decode does not accumulate drift; viewers (`rvc-bt watch`, the console) cannot tell a
replay from a live trial.
"""

from __future__ import annotations

import itertools
import statistics
import threading
import time
from typing import Any

import zenoh

from rvc_bt.recording.reader import Recording
from rvc_bt.transport.bus import TypedPublisher, serve
from rvc_bt.transport.codec import CameraInfo, Frame, JsonMessage, RobotState
from rvc_bt.transport.keys import Keys


def tree_at(rec: Recording, t_s: float) -> dict[str, Any] | None:
    """The last tree snapshot at or before `t_s` seconds after the first one (None before any)."""
    snaps = rec.topics.get("/rvc/bt/snapshot", [])
    if not snaps:
        return None
    t0 = snaps[0][0]
    best = None
    for stamp, data in snaps:
        if stamp - t0 <= t_s + 1e-9:
            best = data
        else:
            break
    return best


def republish(rec: Recording, session: zenoh.Session, keys: Keys, stop: threading.Event, speed: float = 1.0,
              wait_for_subscriber_s: float = 0.0) -> dict[str, int]:
    """Publish the recording's frames, states and snapshots in recorded order and timing (blocks).

    Returns how many of each were published.
    """
    items: list[tuple[float, str, Any]] = []
    for i, (stamp, header) in enumerate(rec.topics.get("/rvc/camera/frame_header", [])):
        items.append((stamp, "frame", (i, header)))
    items += [(stamp, "state", data) for stamp, data in rec.topics.get("/rvc/robot/state", [])]
    items += [(stamp, "snapshot", data) for stamp, data in rec.topics.get("/rvc/bt/snapshot", [])]
    items.sort(key=lambda item: item[0])
    pubs = {"frame": TypedPublisher(session, keys.frame), "state": TypedPublisher(session, keys.robot_state),
            "snapshot": TypedPublisher(session, keys.bt_snapshot)}
    counts = dict.fromkeys(pubs, 0)
    info = recorded_camera_info(rec)
    camera_info = serve(session, keys.camera_info, lambda: info) if info is not None else None
    try:
        if wait_for_subscriber_s > 0:
            pubs["frame"].wait_for_subscribers(wait_for_subscriber_s)
        if not items:
            return counts
        t0, start = items[0][0], time.monotonic()
        for stamp, kind, data in items:
            if stop.wait(max(0.0, start + (stamp - t0) / speed - time.monotonic())):
                break
            if kind == "frame":
                i, header = data
                image = rec.frame_image(i)
                pubs[kind].put(Frame(seq=int(header["seq"]), stamp_s=float(header["stamp_s"]),
                                     width=image.shape[1], height=image.shape[0], encoding="jpeg",
                                     px_per_mm=float(header["px_per_mm"]), image=image))
            elif kind == "state":
                pubs[kind].put(RobotState(seq=int(data["seq"]), stamp_s=float(data["stamp_s"]),
                                          q=tuple(data["q"]), dq=tuple(data["dq"]), mode=data["mode"]))
            else:
                pubs[kind].put(JsonMessage(kind="snapshot", data=data))
            counts[kind] += 1
    finally:
        for pub in pubs.values():
            pub.close()
        if camera_info is not None:
            camera_info.undeclare()
    return counts


def recorded_camera_info(rec: Recording) -> CameraInfo | None:
    """The camera info a viewer queries, from the recorded frames: size, px/mm and the median frame rate
    (None for a recording without frames)."""
    headers = rec.topics.get("/rvc/camera/frame_header", [])
    if not headers:
        return None
    first = headers[0][1]
    stamps = sorted({float(h["stamp_s"]) for _, h in headers})
    gaps = [b - a for a, b in itertools.pairwise(stamps) if b > a]
    rate_hz = 1.0 / statistics.median(gaps) if gaps else 30.0
    return CameraInfo(width=int(first["width"]), height=int(first["height"]), px_per_mm=float(first["px_per_mm"]),
                      frame_rate_hz=round(rate_hz, 3), name="replay")
