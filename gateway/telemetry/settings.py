"""Telemetry settings: the `telemetry:` section of the config, shared by the gateway and the tools."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

ENDPOINT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "unixsock-stream", "ws")
PORT_MAX = 65535      # a TCP/UDP port is 16 bits


def endpoint_problem(endpoint: str, *, listen: bool = False) -> str | None:
    """Why `endpoint` is not a Zenoh endpoint PROTOCOL/HOST:PORT (None when it is). Port 0 (any free
    port) only for a listener: a connection needs a real one."""
    example = "e.g. tcp/127.0.0.1:7447"
    proto, sep, address = endpoint.partition("/")
    if not sep or proto not in ENDPOINT_PROTOCOLS or not address:
        return f"not a Zenoh endpoint PROTOCOL/HOST:PORT with PROTOCOL one of {', '.join(ENDPOINT_PROTOCOLS)} ({example})"
    if proto == "unixsock-stream":
        return None
    address = address.split("?")[0].split("#")[0]
    host, sep, port = address.rpartition(":")
    if not sep or not host:
        return f"no HOST:PORT after {proto}/ ({example})"
    low = 0 if listen else 1
    if not port.isdigit() or not low <= int(port) <= PORT_MAX:
        return f"port {port!r} is not a number in {low}..{PORT_MAX} ({example})"
    return None


@dataclass(frozen=True)
class TelemetrySettings:
    """Where and under which keys the gateway publishes. Defaults keep all traffic on loopback."""

    enabled: bool = True
    vehicle_id: str = "sim"
    key_prefix: str = "dbw"
    mode: str = "peer"                      # zenoh session mode: peer | client
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    status_period_s: float = 1.0
    # A session that cannot open (its listen port taken: another process could then answer as the
    # gateway's telemetry) stops the gateway's start (exit 4) unless this is False.
    required: bool = True
    # A Zenoh json5 file (TLS, authentication, access control) under the settings above; see
    # gateway/telemetry/zenoh_session.py for what it may override.
    zenoh_config: Path | None = None

    @property
    def base_key(self) -> str:
        """`<prefix>/<vehicle>/gateway`: every key the gateway owns starts here."""
        return f"{self.key_prefix}/{self.vehicle_id}/gateway"
