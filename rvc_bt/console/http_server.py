"""The console's HTTP side (stdlib `http.server`, one thread per connection, bound to loopback only).

Routes:
  GET  /                 the page (static/index.html); /static/<file> its script and style
  GET  /stream.mjpg      the live microscope feed, multipart MJPEG (newest frame only: a slow client skips;
                         each part is completed as soon as it is sent, so the last frame of a trial shows)
  GET  /frame.jpg        the newest frame as one JPEG (X-Frame-Seq header); 503 before the first frame
  GET  /events           server-sent events: `status` (tree snapshot, robot mode, e-stop, frame header)
                         on every change and `history` (score/tip points since the last event)
  GET  /api/status       the same status as one JSON object
  POST /api/goal         {"u_px": U, "v_px": V} in original-frame pixels → a Goal on `ui_goal`
  POST /api/estop        {"engaged": true|false} → an EStop (false is the explicit reset)
  POST /api/abort        {} → an e-stop with source "console:abort"

POSTs must be `application/json` from the console's own origin, so another web page open in the same
browser cannot move the robot (a cross-origin JSON POST needs a CORS preflight we never grant).
"""

from __future__ import annotations

import json
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any

from rvc_bt.console.bridge import ABORT_SOURCE, ConsoleBridge
from rvc_bt.console.state import ConsoleState
from rvc_bt.errors import UsageError
from rvc_bt.log import get_logger

_log = get_logger("console.http")

STATIC_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                ".css": "text/css; charset=utf-8", ".svg": "image/svg+xml"}
BOUNDARY = "rvcframe"
# Opens a part: the delimiter and the part's headers. Chromium shows a part only once the next part's headers
# have arrived, so this goes out right after each frame's data, not before the next frame. The length and seq of
# a frame are not known then, so the parts carry no Content-Length (the boundary delimits them, RFC 2046).
_PART_OPEN = f"--{BOUNDARY}\r\nContent-Type: image/jpeg\r\n\r\n".encode("ascii")
MAX_BODY_BYTES = 4096


def _static(name: str) -> bytes | None:
    """A file of rvc_bt/console/static by plain name (no paths), or None."""
    if not name or "/" in name or "\\" in name or name.startswith("."):
        return None
    ref = resources.files("rvc_bt.console").joinpath("static", name)
    return ref.read_bytes() if ref.is_file() else None


class ConsoleServer(ThreadingHTTPServer):
    """The HTTP server with the console's state and bridge; `stop` ends streams and closes the socket."""

    daemon_threads = True

    def __init__(self, port: int, state: ConsoleState, bridge: ConsoleBridge | None,
                 host: str = "127.0.0.1") -> None:
        self.state = state
        self.bridge = bridge
        self.stopping = threading.Event()
        super().__init__((host, port), ConsoleHandler)

    @property
    def port(self) -> int:
        return int(self.server_address[1])

    def stop(self) -> None:
        """Stop serving (blocks until `serve_forever` returns when it runs in another thread)."""
        self.stopping.set()
        self.shutdown()
        self.server_close()


class ConsoleHandler(BaseHTTPRequestHandler):
    """One request; streams loop until the client leaves or the server stops."""

    server: ConsoleServer
    protocol_version = "HTTP/1.1"

    def log_message(self, format: str, *args: Any) -> None:  # quiet: structlog at debug instead
        _log.debug("http", request=self.requestline, detail=format % args)

    # ------------------------------------------------------------------------------------------ GET

    def do_GET(self) -> None:
        path = self.path.split("?", 1)[0]
        if path in ("/", "/index.html"):
            self._static("index.html")
        elif path.startswith("/static/"):
            self._static(path[len("/static/"):])
        elif path == "/stream.mjpg":
            self._mjpeg()
        elif path == "/frame.jpg":
            self._one_frame()
        elif path == "/events":
            self._events()
        elif path == "/api/status":
            self._json(HTTPStatus.OK, self.server.state.status())
        else:
            self._json(HTTPStatus.NOT_FOUND, {"error": f"{path}: no such page"})

    def _static(self, name: str) -> None:
        body = _static(name)
        suffix = name[name.rfind("."):] if "." in name else ""
        if body is None or suffix not in STATIC_TYPES:
            self._json(HTTPStatus.NOT_FOUND, {"error": f"static file {name!r}: not found"})
            return
        self._send(HTTPStatus.OK, body, STATIC_TYPES[suffix], {"Cache-Control": "no-cache"})

    def _one_frame(self) -> None:
        jpeg = self.server.state.jpeg()
        if jpeg is None:
            self._json(HTTPStatus.SERVICE_UNAVAILABLE, {"error": "no frame received yet"})
            return
        self._send(HTTPStatus.OK, jpeg[1], "image/jpeg", {"X-Frame-Seq": str(jpeg[0]), "Cache-Control": "no-store"})

    def _mjpeg(self) -> None:
        """Stream each new frame as one multipart part, completed at once by the next part's opening.

        A browser shows a part only when the next part's headers arrive: with the boundary written only before
        each frame, the page would show frame N when frame N+1 comes and never the last frame of a trial (the
        feed then stays black and the page never finishes loading). The newest frame held goes out at once on
        connect, so a client that connects after the frames stopped still gets it whole.
        """
        state = self.server.state
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", f"multipart/x-mixed-replace; boundary={BOUNDARY}")
        self.send_header("Cache-Control", "no-store")
        self.send_header("Connection", "close")
        self.end_headers()
        self.close_connection = True
        seq = -1  # no frame has seq -1: the newest one held is sent first
        try:
            self.wfile.write(_PART_OPEN)
            self.wfile.flush()
            while not self.server.stopping.is_set():
                if state.wait_frame(seq, 0.5) is None:
                    continue
                jpeg = state.jpeg()
                if jpeg is None:
                    continue
                seq, data = jpeg
                self.wfile.write(data + b"\r\n" + _PART_OPEN)
                self.wfile.flush()
        except (BrokenPipeError, ConnectionResetError, TimeoutError):
            return  # the page went away

    def _events(self) -> None:
        state = self.server.state
        self.send_response(HTTPStatus.OK)
        self.send_header("Content-Type", "text/event-stream")
        self.send_header("Cache-Control", "no-store")
        self.send_header("Connection", "close")
        self.end_headers()
        self.close_connection = True
        version, cursor, first = -1, 0, True
        try:
            while not self.server.stopping.is_set():
                now = state.wait_change(version, 1.0)
                status = state.status()  # also sent on timeout: a heartbeat with the frame age
                version = now
                cursor, points, reset = state.history_since(cursor)
                out = f"event: status\ndata: {json.dumps(status, separators=(',', ':'))}\n\n"
                if points or reset or first:  # a new connection starts its history over
                    history = {"reset": reset or first, "points": points}
                    first = False
                    out += f"event: history\ndata: {json.dumps(history, separators=(',', ':'))}\n\n"
                self.wfile.write(out.encode("utf-8"))
                self.wfile.flush()
        except (BrokenPipeError, ConnectionResetError, TimeoutError):
            return

    # ------------------------------------------------------------------------------------------ POST

    def do_POST(self) -> None:
        path = self.path.split("?", 1)[0]
        problem = self._refuse_foreign()
        if problem:
            self._json(HTTPStatus.FORBIDDEN, {"error": problem})
            return
        body = self._read_json()
        if body is None:
            return
        bridge = self.server.bridge
        if bridge is None:
            self._json(HTTPStatus.SERVICE_UNAVAILABLE, {"error": "console is not attached to a trial"})
            return
        try:
            if path == "/api/goal":
                goal = bridge.publish_goal(_number(body, "u_px"), _number(body, "v_px"))
                self._json(HTTPStatus.OK, {"goal": {"u_px": goal.u_px, "v_px": goal.v_px,
                                                    "stamp_s": goal.stamp_s},
                                           "executive_listening": bridge.goal_listeners()})
            elif path == "/api/estop":
                engaged = body.get("engaged")
                if not isinstance(engaged, bool):
                    raise UsageError(f"/api/estop: field 'engaged': expected true or false, got {engaged!r}")
                estop = bridge.publish_estop(engaged)
                self._json(HTTPStatus.OK, {"estop": {"engaged": estop.engaged, "source": estop.source}})
            elif path == "/api/abort":
                estop = bridge.publish_estop(True, ABORT_SOURCE)
                self._json(HTTPStatus.OK, {"estop": {"engaged": estop.engaged, "source": estop.source}})
            else:
                self._json(HTTPStatus.NOT_FOUND, {"error": f"{path}: no such action"})
        except UsageError as exc:
            self._json(HTTPStatus.BAD_REQUEST, {"error": str(exc)})

    def _refuse_foreign(self) -> str:
        """Why this POST is refused (not JSON, or from another origin), or '' to accept it."""
        ctype = (self.headers.get("Content-Type") or "").split(";", 1)[0].strip().lower()
        if ctype != "application/json":
            return f"expected Content-Type application/json, got {ctype or 'none'!r}"
        host = self.headers.get("Host") or ""
        allowed = {f"127.0.0.1:{self.server.port}", f"localhost:{self.server.port}"}
        if host not in allowed:
            return f"Host {host!r}: expected one of {sorted(allowed)} (the console serves loopback only)"
        origin = self.headers.get("Origin")
        if origin is not None and origin.removeprefix("http://") not in allowed:
            return f"Origin {origin!r}: expected the console's own origin"
        return ""

    def _read_json(self) -> dict[str, Any] | None:
        try:
            length = int(self.headers.get("Content-Length") or 0)
        except ValueError:
            length = -1
        if not 0 <= length <= MAX_BODY_BYTES:
            self._json(HTTPStatus.BAD_REQUEST, {"error": f"body: expected 0..{MAX_BODY_BYTES} bytes"})
            return None
        raw = self.rfile.read(length) if length else b"{}"
        try:
            body = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            self._json(HTTPStatus.BAD_REQUEST, {"error": f"body: expected a JSON object ({exc})"})
            return None
        if not isinstance(body, dict):
            self._json(HTTPStatus.BAD_REQUEST, {"error": f"body: expected a JSON object, got {type(body).__name__}"})
            return None
        return body

    # ------------------------------------------------------------------------------------------ helpers

    def _json(self, status: HTTPStatus, payload: dict[str, Any]) -> None:
        self._send(status, json.dumps(payload).encode("utf-8"), "application/json",
                   {"Cache-Control": "no-store"})

    def _send(self, status: HTTPStatus, body: bytes, ctype: str, headers: dict[str, str]) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        for key, value in headers.items():
            self.send_header(key, value)
        self.end_headers()
        self.wfile.write(body)


def _number(body: dict[str, Any], name: str) -> float:
    value = body.get(name)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise UsageError(f"/api/goal: field {name!r}: expected a number of pixels, got {value!r}")
    try:
        return float(value)
    except OverflowError:  # an integer of hundreds of digits: no pixel, and no float either
        raise UsageError(f"/api/goal: field {name!r}: expected a finite number of pixels, got an integer of "
                         f"{len(str(abs(value)))} digits") from None
