"""Test helpers for real Zenoh: free loopback ports, endpoint pairs, and child processes torn down safely.

Import from tests: `from zenoh_util import free_port, loopback_endpoint, spawn_python, stop_process`
(pytest puts tests/ on sys.path: there is no tests/__init__.py).
"""

from __future__ import annotations

import contextlib
import os
import selectors
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def loopback_endpoint(port: int | None = None) -> str:
    """A Zenoh TCP endpoint on loopback, on a free port unless one is given."""
    return f"tcp/127.0.0.1:{port if port is not None else free_port()}"


def spawn_python(code_or_args: str | Sequence[str], *, env: dict[str, str] | None = None,
                 module: bool = False) -> subprocess.Popen[str]:
    """Start a fresh Python interpreter (never a fork): `python -c CODE`, or `python -m ARGS...`.

    stdout/stderr are piped as text; always pair with `stop_process` in a `finally` or fixture.
    """
    full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
    if module:
        assert not isinstance(code_or_args, str), "module=True takes a list: ['drivers', 'camera', ...]"
        argv = [sys.executable, "-m", *code_or_args]
    elif isinstance(code_or_args, str):
        argv = [sys.executable, "-c", code_or_args]
    else:
        argv = [sys.executable, *code_or_args]
    return subprocess.Popen(argv, cwd=REPO_ROOT, env=full_env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def stop_process(proc: subprocess.Popen[str], timeout_s: float = 5.0) -> tuple[str, str]:
    """Terminate (then kill) a child started here and return its (stdout, stderr); safe to call twice."""
    cached: tuple[str, str] | None = getattr(proc, "_stopped_logs", None)
    if cached is not None:
        return cached
    if proc.poll() is None:
        proc.terminate()
        try:
            out, err = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate(timeout=timeout_s)
    else:
        out, err = proc.communicate(timeout=timeout_s)
    proc._stopped_logs = (out or "", err or "")  # type: ignore[attr-defined]
    return proc._stopped_logs  # type: ignore[attr-defined]


@contextlib.contextmanager
def child_python(code_or_args: str | Sequence[str], *, env: dict[str, str] | None = None,
                 module: bool = False) -> Iterator[subprocess.Popen[str]]:
    """Context manager around `spawn_python` that always stops the child (`stop_process` gives its output)."""
    proc = spawn_python(code_or_args, env=env, module=module)
    try:
        yield proc
    finally:
        stop_process(proc)


def wait_until(condition: Callable[[], bool], timeout_s: float, period_s: float = 0.01) -> bool:
    """Poll `condition` until true or `timeout_s` passes; returns the last result."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(period_s)
    return condition()


def wait_for_line(proc: subprocess.Popen[str], needle: str, timeout_s: float) -> str:
    """Read the child's stdout until a line containing `needle` (returned); raise on timeout or exit."""
    assert proc.stdout is not None, "spawn the child with stdout piped (spawn_python does)"
    deadline = time.monotonic() + timeout_s
    seen: list[str] = []
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        while (left := deadline - time.monotonic()) > 0:
            if not sel.select(timeout=min(left, 0.1)):
                if proc.poll() is not None:
                    break
                continue
            line = proc.stdout.readline()
            if not line:
                break  # EOF: the child exited
            seen.append(line)
            if needle in line:
                return line
    stderr = ""
    if proc.poll() is not None and proc.stderr is not None:
        stderr = proc.stderr.read()
    raise AssertionError(f"child never printed {needle!r} within {timeout_s} s (exit={proc.poll()}); "
                         f"stdout={''.join(seen)[-2000:]!r} stderr={stderr[-2000:]!r}")
