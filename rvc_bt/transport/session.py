"""The one place that opens Zenoh sessions: peer mode, multicast scouting off, explicit endpoints.

Devices and the executive all call `open_session(TransportConfig(...))`; CLI commands add the shared flags
with `add_transport_arguments` and build the config with `TransportConfig.from_args`.
"""

from __future__ import annotations

import argparse
import json
import re
from dataclasses import dataclass
from pathlib import Path

import zenoh

from rvc_bt.errors import DeviceError, UsageError
from rvc_bt.transport.keys import DEFAULT_NS, validate_ns

# <protocol>/<address>[?<metadata>][#<config>], as Zenoh's endpoint parser wants it.
_ENDPOINT = re.compile(r"^[a-z][a-z0-9+-]*/[^\s/?#][^\s?#]*(\?[^\s#]*)?(#\S*)?$")
# Protocols whose address is <host>:<port> (IPv6 hosts in brackets): the port is checked too.
_HOST_PORT_PROTOCOLS = frozenset({"tcp", "udp", "tls", "quic", "ws"})
_PORT = re.compile(r":(\d+)$")
PORT_RANGE = (1, 65535)


def validate_endpoint(endpoint: str, *, role: str) -> str:
    """Return `endpoint` if it looks like `tcp/127.0.0.1:7447` (with a port in 1..65535 for the host:port
    protocols); raise UsageError naming the flag (`--<role>`) and the endpoint otherwise."""
    if not isinstance(endpoint, str) or not _ENDPOINT.match(endpoint):
        raise UsageError(
            f"--{role} endpoint {endpoint!r}: expected <protocol>/<address>, e.g. 'tcp/127.0.0.1:7447'"
        )
    protocol, address = endpoint.split("/", 1)
    if protocol in _HOST_PORT_PROTOCOLS:
        _check_port(endpoint, re.split(r"[?#]", address, maxsplit=1)[0], role=role)
    return endpoint


def _check_port(endpoint: str, address: str, *, role: str) -> None:
    """Refuse a host:port address whose port is missing or outside 1..65535 (Zenoh's own message is raw)."""
    match = _PORT.search(address)
    low, high = PORT_RANGE
    if match is None:
        raise UsageError(f"--{role} endpoint {endpoint!r}: expected <host>:<port>, e.g. 'tcp/127.0.0.1:7447'")
    port = int(match.group(1))
    if not low <= port <= high:
        raise UsageError(f"--{role} endpoint {endpoint!r}: port {port} is outside {low}..{high}")


@dataclass(frozen=True)
class TransportConfig:
    """Where a process meets the others: endpoints to connect to / listen on, an optional Zenoh file."""

    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    config_file: Path | None = None
    ns: str = DEFAULT_NS

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> TransportConfig:
        """Build from the flags that `add_transport_arguments` declared."""
        config_file = getattr(args, "zenoh_config", None)
        return cls(
            connect=tuple(getattr(args, "connect", None) or ()),
            listen=tuple(getattr(args, "listen", None) or ()),
            config_file=Path(config_file) if config_file else None,
            ns=ns_flag(args),
        )


def ns_flag(args: argparse.Namespace) -> str:
    """The `--ns` value, checked (UsageError naming `--ns`); the default namespace when none was declared."""
    ns = getattr(args, "ns", None)
    if ns is None:
        return DEFAULT_NS
    try:
        return validate_ns(ns)
    except UsageError as exc:
        raise UsageError(f"--ns: {exc}") from None


def add_transport_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare --connect/--listen/--zenoh-config/--ns, the flags every networked command shares."""
    parser.add_argument("--connect", action="append", default=[], metavar="EP",
                        help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    parser.add_argument("--listen", action="append", default=[], metavar="EP",
                        help="Zenoh endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    parser.add_argument("--zenoh-config", default=None, metavar="F",
                        help="Zenoh JSON5 config file; --connect/--listen override its endpoints")
    parser.add_argument("--ns", default=DEFAULT_NS, help=f"key namespace (default {DEFAULT_NS})")


def build_zenoh_config(config: TransportConfig) -> zenoh.Config:
    """Translate our config to a zenoh.Config; raise UsageError naming a bad file or endpoint."""
    validate_ns(config.ns)
    for ep in config.connect:
        validate_endpoint(ep, role="connect")
    for ep in config.listen:
        validate_endpoint(ep, role="listen")
    if config.config_file is not None:
        path = Path(config.config_file)
        if not path.is_file():
            raise UsageError(f"Zenoh config file {str(path)!r}: not found (expected a JSON5 file)")
        try:
            zconf = zenoh.Config.from_file(str(path))
        except zenoh.ZError as exc:
            raise UsageError(f"Zenoh config file {str(path)!r}: cannot be parsed: {exc}") from exc
    else:
        zconf = zenoh.Config()
        zconf.insert_json5("mode", '"peer"')
    # Never multicast: tests run in parallel and a lab network must not join a surgery by accident.
    zconf.insert_json5("scouting/multicast/enabled", "false")
    if config.connect:
        _insert_endpoints(zconf, "connect/endpoints", config.connect)
    if config.listen:
        _insert_endpoints(zconf, "listen/endpoints", config.listen)
    return zconf


def _insert_endpoints(zconf: zenoh.Config, key: str, endpoints: tuple[str, ...]) -> None:
    try:
        zconf.insert_json5(key, json.dumps(list(endpoints)))
    except zenoh.ZError as exc:
        raise UsageError(f"{key} {list(endpoints)!r}: rejected by Zenoh: {exc}") from exc


def open_session(config: TransportConfig) -> zenoh.Session:
    """Open a Zenoh session (peer, no multicast); the caller closes it.

    Does not block waiting for peers: an unreachable connect endpoint is retried by Zenoh in the background.

    Raises:
        UsageError: a malformed endpoint, a missing or unparsable config file, a bad namespace, a listen
            endpoint already in use (another process holds the port: choose another --listen).
        DeviceError: Zenoh refused to open for another reason.
    """
    zconf = build_zenoh_config(config)
    try:
        return zenoh.open(zconf)
    except zenoh.ZError as exc:
        if "Address already in use" in str(exc):
            where = ", ".join(config.listen) or f"the endpoints of {config.config_file}"
            raise UsageError(f"--listen {where}: address already in use (another process holds the port; "
                             "choose another --listen or stop that process)") from exc
        raise DeviceError(
            f"Zenoh session (connect={list(config.connect)}, listen={list(config.listen)}, "
            f"config_file={str(config.config_file) if config.config_file else None}) failed to open: {exc}"
        ) from exc
