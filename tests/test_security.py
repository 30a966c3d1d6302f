"""Secured Zenoh (config/zenoh/, docs/security.md): TLS + user/password + an ACL on the robot device.

The simulator runs as a child with `config/zenoh/robot-device.json5` (certificates made here by
`config/zenoh/make-certs.sh` with openssl). Only the "executive" login may put on `*/robot/command`:
a session without credentials cannot even connect, a "viewer" login reads the state but its commands
never reach the robot, and the executive's commands move it. A second test runs the same over a veth
pair between two network namespaces made here (skipped where `ip netns` is not permitted).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
import uuid
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from zenoh_util import REPO_ROOT, free_port, spawn_python, stop_process, wait_for_line

CONFIG = REPO_ROOT / "config/zenoh"
pytestmark = [pytest.mark.timeout(180),
              pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is not installed")]

# A client in its own process: connect with CONFIG, then for 4 s answer each state with a +Z command
# (lockstep: seq = state seq). Prints the first and last state it saw as "first SEQ Z" / "last SEQ Z MODE".
CLIENT = r"""
import sys, time
from pathlib import Path
from rvc_bt.transport.bus import TypedPublisher, TypedSubscriber
from rvc_bt.transport.codec import RobotCommand, RobotState
from rvc_bt.transport.keys import Keys
from rvc_bt.transport.session import TransportConfig, open_session
config, endpoint, sender = Path(sys.argv[1]), sys.argv[2], sys.argv[3]
keys = Keys("rvc")
s = open_session(TransportConfig(connect=(endpoint,), config_file=config))
pub = TypedPublisher(s, keys.robot_command, express=True)
seen = []
def on_state(st):
    seen.append(st)
    pub.put(RobotCommand(seq=st.seq, stamp_s=st.stamp_s, deadline_s=st.stamp_s + 0.05,
                         dq=(0.0, 0.0, 5e-4, 0.0, 0.0), sender=sender))
sub = TypedSubscriber(s, keys.robot_state, RobotState, on_state)
time.sleep(4.0)
sub.close()
if seen:
    print(f"first {seen[0].seq} {seen[0].q[2]:.9f}", flush=True)
    print(f"last {seen[-1].seq} {seen[-1].q[2]:.9f} {seen[-1].mode}", flush=True)
else:
    print("no state", flush=True)
pub.close(); s.close()
"""


@dataclass
class Secured:
    device: Path
    executive: Path
    viewer: Path
    plain: Path  # TLS only: no login


def _configs(tmp: Path, executive_password: str = "CHANGE-ME-executive") -> Secured:
    """Certificates (openssl), a credentials file and the config files rewritten to point at them."""
    certs = tmp / "certs"
    subprocess.run(["sh", str(CONFIG / "make-certs.sh"), str(certs), "10.77.0.1"], check=True,
                   capture_output=True, timeout=60)
    shutil.copy(CONFIG / "credentials.txt.example", tmp / "credentials.txt")

    def rewrite(name: str, **replace: str) -> Path:
        text = (CONFIG / name).read_text()
        text = text.replace("config/zenoh/certs/", f"{certs}/")
        text = text.replace("config/zenoh/credentials.txt", str(tmp / "credentials.txt"))
        for old, new in replace.items():
            text = text.replace(old, new)
        out = tmp / name
        out.write_text(text)
        return out

    plain = tmp / "plain.json5"
    plain.write_text('{ mode: "peer", transport: { link: { tls: { root_ca_certificate: "%s" } } } }'
                     % (certs / "ca.pem"))
    return Secured(device=rewrite("robot-device.json5"),
                   executive=rewrite("executive.json5", **{"CHANGE-ME-executive": executive_password}),
                   viewer=rewrite("viewer.json5"), plain=plain)


@pytest.fixture
def secured(tmp_path: Path) -> Secured:
    return _configs(tmp_path)


def _client(config: Path, endpoint: str, sender: str, netns: str | None = None) -> tuple[str, str]:
    argv = [sys.executable, "-c", CLIENT, str(config), endpoint, sender]
    if netns is not None:
        argv = ["ip", "netns", "exec", netns, *argv]
    proc = subprocess.run(argv, cwd=REPO_ROOT, capture_output=True, text=True, timeout=90,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})
    return proc.stdout, proc.stderr


def _parse(stdout: str) -> dict[str, list[str]]:
    return {line.split()[0]: line.split()[1:] for line in stdout.splitlines() if line.split()}


@contextlib.contextmanager
def _simulator(config: Path, listen: str, netns: str | None = None) -> Iterator[subprocess.Popen[str]]:
    args = ["-m", "sim", "--seed", "1", "--no-render", "--zenoh-config", str(config), "--listen", listen,
            "--log-format", "json", "--log-level", "warning"]
    if netns is None:
        proc = spawn_python(args)
    else:
        proc = subprocess.Popen(["ip", "netns", "exec", netns, sys.executable, *args], cwd=REPO_ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "PYTHONUNBUFFERED": "1"})
    try:
        wait_for_line(proc, "rvc-bt sim ready", 90.0)
        yield proc
    finally:
        stop_process(proc)


def _check_only_the_executive_moves_the_robot(secured: Secured, endpoint: str,
                                               netns: str | None = None) -> tuple[int, int]:
    """Run every client against the secured device; returns (steps the viewer made, steps the executive made)."""
    plain, _ = _client(secured.plain, endpoint, "executive", netns)
    assert _parse(plain) == {"no state": []} or "no" in _parse(plain), f"no login but got states: {plain}"
    wrong = _configs_wrong_password(secured)
    out, _ = _client(wrong, endpoint, "executive", netns)
    assert "no" in _parse(out), f"wrong password but got states: {out}"
    out, err = _client(secured.viewer, endpoint, "executive", netns)  # claims to be the executive: no use
    seen = _parse(out)
    assert "first" in seen, f"the viewer login should read the state: {out} {err[-2000:]}"
    assert seen["first"][0] == seen["last"][0] == "0", f"a viewer's command stepped the robot: {out}"
    assert seen["first"][1] == seen["last"][1]
    viewer_steps = int(seen["last"][0])
    out, err = _client(secured.executive, endpoint, "executive", netns)
    seen = _parse(out)
    assert "last" in seen, f"the executive login got no state: {out} {err[-2000:]}"
    assert int(seen["last"][0]) >= 10, f"the executive's commands did not step the robot: {out}"
    assert float(seen["last"][1]) > float(seen["first"][1]) + 1e-6, f"the robot did not move up: {out}"
    return viewer_steps, int(seen["last"][0])


def _configs_wrong_password(secured: Secured) -> Path:
    out = secured.executive.with_name("executive-wrong.json5")
    out.write_text(secured.executive.read_text().replace('password: "CHANGE-ME-executive"',
                                                          'password: "not-the-password"'))
    return out


def test_only_the_executive_login_can_move_the_robot(secured: Secured) -> None:
    endpoint = f"tls/localhost:{free_port()}"
    with _simulator(secured.device, endpoint):
        viewer_steps, executive_steps = _check_only_the_executive_moves_the_robot(secured, endpoint)
    assert viewer_steps == 0 and executive_steps >= 10


def _netns_permitted() -> str | None:
    if shutil.which("ip") is None:
        return "the ip tool is not installed"
    if os.geteuid() != 0:
        return "ip netns needs root"
    probe = f"rvcprobe{uuid.uuid4().hex[:6]}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"ip netns add is not permitted here: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


@pytest.fixture
def two_namespaces() -> Iterator[tuple[str, str, str]]:
    """Namespaces dev/exe joined by a veth pair: 10.77.0.1 (device) and 10.77.0.2 (executive)."""
    why = _netns_permitted()
    if why is not None:
        pytest.skip(why)
    tag = uuid.uuid4().hex[:6]
    dev, exe = f"rvcdev{tag}", f"rvcexe{tag}"
    made: list[str] = []

    def ip(*args: str) -> None:
        subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=10)

    try:
        for ns in (dev, exe):
            ip("netns", "add", ns)
            made.append(ns)
        ip("-n", dev, "link", "add", "veth-d", "type", "veth", "peer", "name", "veth-e", "netns", exe)
        ip("-n", dev, "addr", "add", "10.77.0.1/30", "dev", "veth-d")
        ip("-n", exe, "addr", "add", "10.77.0.2/30", "dev", "veth-e")
        for ns, link in ((dev, "veth-d"), (exe, "veth-e")):
            ip("-n", ns, "link", "set", link, "up")
            ip("-n", ns, "link", "set", "lo", "up")
        yield dev, exe, "10.77.0.1"
    finally:
        for ns in made:  # deleting a namespace deletes its end of the veth pair, and so the pair
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def test_secured_zenoh_across_network_namespaces(secured: Secured,
                                                 two_namespaces: tuple[str, str, str]) -> None:
    dev, exe, device_ip = two_namespaces
    port = free_port()
    with _simulator(secured.device, f"tls/{device_ip}:{port}", netns=dev):
        viewer_steps, executive_steps = _check_only_the_executive_moves_the_robot(
            secured, f"tls/{device_ip}:{port}", netns=exe)
    assert viewer_steps == 0 and executive_steps >= 10
