"""Zenoh endpoints and the one locked-down session configuration, as plain data.

Nothing here imports Zenoh (only the e-stop and telemetry do, `pyproject.toml`); this module
says, in one place, what a Zenoh session of the runtime may do on the network:

- it listens only on the endpoints it is given and connects only to those it is given;
- no multicast scouting (it neither looks for peers nor answers anyone looking) and no gossip
  (peers do not tell it about other peers, and it tells nobody about its own);
- no admin space, no plugins, a bounded number of sessions.

So every node it exchanges data with reached it through an endpoint the operator configured
(a Zenoh sample does not say where it came from: restricting the links is how a session
restricts its senders). Endpoints are `tcp/<host>:<port>` (host: an IPv4 address, a bracketed
IPv6 address or a host name; port 1..65535); other link protocols need settings (certificates)
this runtime does not configure yet.
"""

from __future__ import annotations

import errno
import ipaddress
import re
import socket
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from hal.errors import ConfigError
from hal.schema import MaxLen

MAX_ENDPOINTS = 16
"""Most endpoints a Zenoh session is given to listen on or connect to."""
ENDPOINT_MAX_CHARS = 270
"""Longest endpoint string ("tcp/" + a 253-character host name + ":65535")."""
Endpoint = Annotated[str, MaxLen(ENDPOINT_MAX_CHARS)]
"""A Zenoh endpoint, `tcp/<host>:<port>` (e.g. tcp/127.0.0.1:7447)."""
EndpointList = Annotated[tuple[Endpoint, ...], MaxLen(MAX_ENDPOINTS)]

_ENDPOINT = re.compile(r"tcp/(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(?P<port>[0-9]{1,5})")
_HOST_NAME = re.compile(r"(?!-)[A-Za-z0-9-]{1,63}(?<!-)(\.(?!-)[A-Za-z0-9-]{1,63}(?<!-))*\.?")


@dataclass(frozen=True, slots=True)
class TcpEndpoint:
    """A parsed `tcp/<host>:<port>` endpoint."""

    host: str
    """IPv4 address, IPv6 address (without brackets) or host name."""
    port: int

    def __str__(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"tcp/{host}:{self.port}"

    @property
    def is_loopback(self) -> bool:
        """True for 127.0.0.0/8, ::1 and localhost (reachable from this machine only)."""
        if self.host.lower().rstrip(".") == "localhost":
            return True
        try:
            return ipaddress.ip_address(self.host).is_loopback
        except ValueError:
            return False


def parse_endpoint(text: str, *, source: str = "argument", key: str = "endpoint") -> TcpEndpoint:
    """Parse `tcp/<host>:<port>`; anything else is a `ConfigError` naming `key`."""
    expected = "tcp/<host>:<port>, e.g. tcp/127.0.0.1:7447"
    m = _ENDPOINT.fullmatch(text) if isinstance(text, str) else None
    if m is None:
        raise ConfigError("not a Zenoh TCP endpoint", source=source, key=key, expected=expected, found=text)
    host, port = m["host"], int(m["port"])
    if host.startswith("["):
        host = host[1:-1]
        try:
            ipaddress.IPv6Address(host)
        except ValueError:
            raise ConfigError("invalid IPv6 address", source=source, key=key, expected=expected, found=text) from None
    elif not _is_ipv4(host) and (len(host) > 253 or not _HOST_NAME.fullmatch(host) or host.replace(".", "").isdigit()):
        raise ConfigError("invalid host", source=source, key=key, expected=expected, found=text)
    if not 1 <= port <= 65535:
        raise ConfigError("port out of range", source=source, key=key, expected="a port in [1, 65535]", found=text)
    return TcpEndpoint(host, port)


def _is_ipv4(host: str) -> bool:
    try:
        ipaddress.IPv4Address(host)
    except ValueError:
        return False
    return True


def check_endpoints(endpoints: Sequence[str], *, source: str, key: str) -> tuple[TcpEndpoint, ...]:
    """Parse every endpoint (errors name `key[i]`); duplicates are refused."""
    parsed = tuple(parse_endpoint(e, source=source, key=f"{key}[{i}]") for i, e in enumerate(endpoints))
    seen: set[TcpEndpoint] = set()
    for i, ep in enumerate(parsed):
        if ep in seen:
            raise ConfigError("duplicate endpoint", source=source, key=f"{key}[{i}]", found=str(ep))
        seen.add(ep)
    return parsed


def probe_listen(endpoint: TcpEndpoint, *, source: str, key: str) -> None:
    """Check that this machine can listen on `endpoint` now (bind a TCP socket, then close it).

    Zenoh's own error for a port in use is a long Rust message; this one names the key, so a
    CLI can refuse with one line before anything moves. (Someone can still take the port between
    this check and the session's bind: the session's error is then reported under the same key.)

    Raises:
        ConfigError: the host does not resolve, is not an address of this machine, or the port
            is in use or not allowed.
    """
    try:
        infos = socket.getaddrinfo(endpoint.host, endpoint.port, type=socket.SOCK_STREAM)
    except (socket.gaierror, UnicodeError) as exc:
        raise ConfigError(f"cannot resolve host: {exc}", source=source, key=key, found=str(endpoint)) from None
    family, _, _, _, addr = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as Zenoh's listener does
        try:
            s.bind(addr)
        except OSError as exc:
            why = {
                errno.EADDRINUSE: "port already in use (another shs-run or Zenoh router?)",
                errno.EADDRNOTAVAIL: "not an address of this machine",
                errno.EACCES: "permission denied (ports below 1024 need privileges)",
            }.get(exc.errno or 0, exc.strerror or str(exc))
            raise ConfigError(f"cannot listen: {why}", source=source, key=key, found=str(endpoint)) from None


def session_config(
    *,
    mode: Literal["peer", "client"],
    listen: Sequence[str | TcpEndpoint] = (),
    connect: Sequence[str | TcpEndpoint] = (),
    max_sessions: int = 8,
) -> dict[str, Any]:
    """The Zenoh configuration (as JSON data for `zenoh.Config.from_json5`) of a runtime session.

    Args:
        mode: "peer" (listens and/or connects) or "client" (connects only, e.g. to a router).
        listen: the only endpoints it listens on (a client listens on none).
        connect: the only endpoints it connects to.
        max_sessions: most remote nodes connected at once (bounds what a flood can open).
    """
    if mode == "client" and listen:
        raise ValueError("a Zenoh client does not listen")
    return {
        "mode": mode,
        "listen": {"endpoints": [str(e) for e in listen]},
        "connect": {"endpoints": [str(e) for e in connect]},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "adminspace": {"enabled": False, "permissions": {"read": False, "write": False}},
        "plugins_loading": {"enabled": False},
        "transport": {"unicast": {"max_sessions": max_sessions}},
    }
