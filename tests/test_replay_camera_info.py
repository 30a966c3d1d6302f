"""`rvc-bt replay` serves camera info from the recorded frames (size, px/mm, frame rate), as a live camera
does: a viewer that queries it before subscribing (the console, a driver check) gets an answer. Real Zenoh
sessions; the recording is a small fake of our reader's interface."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import numpy as np
from zenoh_util import free_port

from rvc_bt.replay.player import recorded_camera_info, republish
from rvc_bt.transport.bus import query
from rvc_bt.transport.codec import CameraInfo
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, open_session


def _recording(n_frames: int) -> SimpleNamespace:
    headers = [(i / 30.0, {"seq": i, "stamp_s": i / 30.0, "width": 8, "height": 6, "px_per_mm": 136.33})
               for i in range(n_frames)]
    return SimpleNamespace(topics={"/rvc/camera/frame_header": headers},
                           frame_image=lambda i: np.zeros((6, 8, 3), np.uint8))


def test_camera_info_comes_from_the_recorded_frames() -> None:
    info = recorded_camera_info(_recording(10))  # type: ignore[arg-type]
    assert info == CameraInfo(width=8, height=6, px_per_mm=136.33, frame_rate_hz=30.0, name="replay")
    assert recorded_camera_info(_recording(0)) is None  # type: ignore[arg-type]


def test_a_replay_answers_camera_info_queries_while_it_runs() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys("rvc")
    player = open_session(TransportConfig(listen=(endpoint,)))
    viewer = open_session(TransportConfig(connect=(endpoint,)))
    stop = threading.Event()
    thread = threading.Thread(target=republish, args=(_recording(300), player, keys, stop), daemon=True)
    thread.start()
    try:
        info = query(viewer, keys.camera_info, CameraInfo, 10.0)
        assert (info.width, info.height, info.frame_rate_hz, info.name) == (8, 6, 30.0, "replay")
    finally:
        stop.set()
        thread.join(10.0)
        viewer.close()
        player.close()
    assert not thread.is_alive()
