"""`Console`: one Zenoh bridge and one HTTP server around a shared `ConsoleState`, started and stopped
together (what `rvc-bt console` runs, and what `rvc-bt run --console` can embed)."""

from __future__ import annotations

import threading
from types import TracebackType

from rvc_bt.console.bridge import ConsoleBridge
from rvc_bt.console.http_server import ConsoleServer
from rvc_bt.console.state import ConsoleState
from rvc_bt.errors import UsageError
from rvc_bt.transport.session import TransportConfig


class Console:
    """Attach to the trial described by `config` and serve the page on 127.0.0.1:`port` (0: any free port);
    `flag` is the option the port came from, for messages (`--port`; `run` passes `--console`).

    Raises:
        UsageError: the port is taken or not allowed (or a transport flag is bad).
        DeviceError: Zenoh would not open.
    """

    def __init__(self, config: TransportConfig, port: int = 8080, flag: str = "--port") -> None:
        if not 0 <= port <= 65535:
            raise UsageError(f"{flag} {port}: expected 0..65535")
        self.state = ConsoleState()
        self.bridge = ConsoleBridge(config, self.state)
        try:
            self.server = ConsoleServer(port, self.state, self.bridge)
        except OSError as exc:
            self.bridge.close()
            raise UsageError(f"{flag} {port}: cannot serve on 127.0.0.1:{port}: {exc.strerror or exc}") from exc
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.server.port}/"

    def start(self) -> Console:
        """Serve in a background thread (returns at once)."""
        self._thread = threading.Thread(target=self.server.serve_forever, name="console-http", daemon=True)
        self._thread.start()
        return self

    def serve_forever(self) -> None:
        """Serve in this thread until `close` is called from another thread (or KeyboardInterrupt)."""
        self.server.serve_forever(poll_interval=0.2)

    def close(self) -> None:
        """Stop the HTTP server and close the Zenoh session; safe to call twice."""
        if not self.server.stopping.is_set():
            self.server.stopping.set()
            if self._thread is not None:
                self.server.shutdown()
                self._thread.join(timeout=5.0)
            self.server.server_close()
            self.bridge.close()

    def __enter__(self) -> Console:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
