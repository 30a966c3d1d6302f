"""The console's multipart MJPEG stream (`/stream.mjpg`), read over a raw HTTP connection: every part is
complete on its own (JPEG bytes, then the boundary), so a browser shows frame N as soon as it is sent and a
client that connects after the frames stopped (trial over, simulator gone, e-stop) still gets the newest
frame whole. No Zenoh: the server runs on a `ConsoleState` fed directly.
"""

from __future__ import annotations

import http.client
import threading
from collections.abc import Iterator

import cv2
import numpy as np
import pytest

from rvc_bt.console.http_server import BOUNDARY, ConsoleServer
from rvc_bt.console.state import ConsoleState
from rvc_bt.transport.codec import Frame

READ_TIMEOUT_S = 3.0  # a part that is not complete within this is never completed by the old server


def _frame(seq: int, width: int = 64, height: int = 48) -> Frame:
    rng = np.random.default_rng(seq)
    image = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
    return Frame(seq=seq, stamp_s=seq / 30, width=width, height=height, encoding="bgr8", px_per_mm=136.33,
                 image=image)


@pytest.fixture
def served() -> Iterator[tuple[ConsoleServer, ConsoleState]]:
    """A console HTTP server (no bridge) on a free loopback port, serving in a thread."""
    state = ConsoleState()
    server = ConsoleServer(0, state, None)
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    try:
        yield server, state
    finally:
        server.stop()
        thread.join(timeout=5.0)


OPENING = f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\n\r\n".encode("ascii")  # a part's delimiter + headers


def _open_stream(port: int) -> http.client.HTTPResponse:
    """GET /stream.mjpg; the stream must open its first part at once (delimiter and part headers)."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=READ_TIMEOUT_S)
    conn.request("GET", "/stream.mjpg")
    res = conn.getresponse()
    assert res.status == 200
    assert res.headers["Content-Type"] == f"multipart/x-mixed-replace; boundary={BOUNDARY}"
    assert res.fp.read(len(OPENING)) == OPENING
    return res


def _read_part(res: http.client.HTTPResponse) -> bytes:
    """The body of the part now open, complete only once the next part is opened after it (what Chromium
    needs to show it): raises TimeoutError when that opening does not come."""
    buffer = b""
    while (end := buffer.find(b"\r\n" + OPENING)) < 0:
        chunk = res.fp.read1(65536)
        assert chunk, f"stream closed after {len(buffer)} bytes"
        buffer += chunk
    assert end + 2 + len(OPENING) == len(buffer), "nothing but the opening follows the part before a new frame"
    return buffer[:end]


def _decoded_shape(jpeg: bytes) -> tuple[int, ...]:
    return tuple(cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR).shape)


def test_the_first_part_is_complete_without_a_further_frame(served) -> None:
    server, state = served
    state.on_frame(_frame(7))  # the only frame: nothing follows it (trial over)
    res = _open_stream(server.port)
    body = _read_part(res)  # the old server opened a part only when the next frame came: timeout
    assert body == state.jpeg()[1] and _decoded_shape(body) == (48, 64, 3)
    res.close()


def test_a_client_connecting_after_frames_stopped_gets_the_newest_frame_then_new_ones(served) -> None:
    server, state = served
    for seq in (1, 2, 3):
        state.on_frame(_frame(seq))
    late = _open_stream(server.port)
    newest = state.jpeg()
    assert newest is not None and newest[0] == 3 and _read_part(late) == newest[1]
    state.on_frame(_frame(4, 32, 24))  # frames resume: the next part is complete at once too
    assert _decoded_shape(_read_part(late)) == (24, 32, 3)
    late.close()
