"""Open a Zenoh session from explicit endpoints, with nothing left to Zenoh's defaults that could
reach beyond what the config names.

Zenoh's own defaults would listen on every interface (`tcp/[::]:0` for a peer), scout by
multicast and gossip: a peer tells its neighbours the locators of the peers it knows, and each
neighbour then dials them (gossip autoconnect). Gossip would let any peer that reaches the gateway
choose whom the gateway connects to, including an address off the host. So the gateway and the
tools pass their listen/connect lists explicitly, turn multicast scouting off unless asked, and turn
gossip off entirely: the session connects to exactly the configured endpoints and accepts on its
listeners, nothing else (tests/test_faults.py::test_zenoh_gateway_dials_no_gossiped_peer).

A fleet deployment gives Zenoh its own json5 file (`telemetry.zenoh_config`: TLS certificates,
user/password authentication, access control, transport tuning). It is read with
`zenoh.Config.from_file` and is the base: every setting it makes stays. What it leaves out is
set as above: the mode, the config's listen and connect endpoints (loopback by default) and
multicast scouting off (`telemetry.multicast_scouting`). Gossip stays off whatever the file says:
with it any peer could choose whom the gateway dials. The trade-off: a file that names its own
endpoints or turns multicast scouting on is trusted with them (it is the operator's), so a file can
open the gateway beyond loopback where the YAML alone cannot.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import zenoh

from ..errors import TelemetryUnavailable, UserError

# Reconnect quickly when the other side restarts (a gateway restart, a router reboot):
# Zenoh's default starts at 1 s; the first records after a restart would be lost for nothing.
CONNECT_RETRY = "{period_init_ms: 100, period_max_ms: 1000, period_increase_factor: 2}"


def _unset(conf: zenoh.Config, key: str) -> bool:
    """Whether `key` still has Zenoh's built-in value (the file, if any, did not set it)."""
    return conf.get_json(key) == zenoh.Config().get_json(key)


def read_zenoh_file(path: str | Path) -> zenoh.Config:
    """A Zenoh json5 config file; `UserError` naming `telemetry.zenoh_config` when it cannot be read."""
    try:
        return zenoh.Config.from_file(str(path))
    except zenoh.ZError as exc:
        detail = " ".join(_first_line(exc).split()) if Path(path).is_file() else "file not found"
        raise UserError(f"telemetry.zenoh_config: {path}: {detail}") from None


def zenoh_config(mode: str, listen: Sequence[str], connect: Sequence[str],
                 multicast_scouting: bool = False, config_file: str | Path | None = None,
                 own_endpoints: bool = False) -> zenoh.Config:
    """A zenoh.Config with exactly these endpoints (over `config_file`'s own settings, see the module
    docstring; `own_endpoints`: these endpoints even where the file names others, for a tool that
    reads the gateway's file for its TLS or credentials but must not listen where the gateway does).
    Raises UserError naming a bad endpoint or an unreadable file."""
    if mode not in ("peer", "client"):
        raise UserError(f"telemetry.mode: expected 'peer' or 'client', got {mode!r}")
    conf = zenoh.Config() if config_file is None else read_zenoh_file(config_file)
    if _unset(conf, "mode"):
        conf.insert_json5("mode", json.dumps(mode))
    if _unset(conf, "scouting/multicast/enabled"):
        conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(multicast_scouting)))
    # No gossip (so no gossip autoconnect) and no multicast autoconnect: only the configured
    # endpoints are ever dialled, whatever other peers advertise.
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("scouting/gossip/autoconnect", '{router: [], peer: []}')
    conf.insert_json5("scouting/multicast/autoconnect", '{router: [], peer: []}')
    for name, endpoints in (("listen", listen), ("connect", connect)):
        if not own_endpoints and not _unset(conf, f"{name}/endpoints"):
            continue
        try:
            conf.insert_json5(f"{name}/endpoints", json.dumps(list(endpoints)))
        except zenoh.ZError as exc:
            raise UserError(f"telemetry.{name}: {list(endpoints)}: {_first_line(exc)}") from None
    if _unset(conf, "connect/retry"):
        conf.insert_json5("connect/retry", CONNECT_RETRY)
    # A peer with nothing to reach must still open (the tools may start before the gateway).
    if _unset(conf, "connect/exit_on_failure"):
        conf.insert_json5("connect/exit_on_failure", "false")
    return conf


def open_session(mode: str, listen: Sequence[str], connect: Sequence[str],
                 multicast_scouting: bool = False, config_file: str | Path | None = None,
                 own_endpoints: bool = False) -> zenoh.Session:
    """zenoh.open with our config; a malformed endpoint is a UserError, a port in use (or any other
    reason the session cannot open) `TelemetryUnavailable`."""
    conf = zenoh_config(mode, listen, connect, multicast_scouting, config_file, own_endpoints)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        raise TelemetryUnavailable(f"telemetry: cannot open a Zenoh session (listen {list(listen)}, connect "
                        f"{list(connect)}): {_first_line(exc)}") from None


def _first_line(exc: BaseException) -> str:
    """Zenoh errors carry the Rust source location after ' at '; keep the human part."""
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return text.split(" at /")[0]
