"""What every telemetry tool shares: where to connect, how to read a record, how to notice loss.

A tool is a Zenoh peer (or client) that listens on nothing and connects to the gateway's endpoint
on loopback (default), to a router given by --connect, or to the endpoints named in a gateway
config file (--config: its `telemetry:` section). Multicast scouting stays off unless --scout.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from dbw_gateway.config import load_telemetry_settings as read_config_telemetry
from dbw_gateway.errors import UserError
from dbw_gateway.telemetry import schema

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
WILDCARD_HOSTS = {"0.0.0.0": "127.0.0.1", "[::]": "[::1]"}   # a listen-anywhere address, reached locally


# --------------------------------------------------------------------------------- where to connect


@dataclass(frozen=True)
class Target:
    """The Zenoh side of a tool: how to open its session and which keys the gateway uses."""

    connect: tuple[str, ...]
    mode: str = "peer"
    multicast_scouting: bool = False
    key_prefix: str = "dbw"
    vehicle_id: str = "sim"
    zenoh_config: Path | None = None      # Zenoh json5 file (TLS, credentials); endpoints stay the tool's

    @property
    def base_key(self) -> str:
        return f"{self.key_prefix}/{self.vehicle_id}/gateway"

    def key(self, expr: str | None, default_leaf: str) -> str:
        """A key expression: absolute if it contains '/', else a leaf under the gateway's base key."""
        expr = expr or default_leaf
        return expr if "/" in expr else f"{self.base_key}/{expr}"


def add_connection_args(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("connection")
    group.add_argument("--connect", action="append", metavar="ENDPOINT", type=connect_endpoint,
                       help=f"Zenoh endpoint of the gateway or a router (repeatable; default "
                            f"{DEFAULT_ENDPOINT}, or the endpoints of --config)")
    group.add_argument("--config", type=Path, metavar="YAML",
                       help="gateway config file: endpoints, key prefix and vehicle id from its telemetry section")
    group.add_argument("--prefix", metavar="PREFIX", help="key prefix (default: config's, else 'dbw')")
    group.add_argument("--vehicle", metavar="ID", help="vehicle id (default: config's, else 'sim')")
    group.add_argument("--mode", choices=("peer", "client"), help="Zenoh session mode (default peer)")
    group.add_argument("--scout", action="store_true", help="enable Zenoh multicast scouting (off by default)")
    group.add_argument("--zenoh-config", type=Path, metavar="JSON5",
                       help="Zenoh json5 config for TLS or credentials (default: --config's "
                            "telemetry.zenoh_config, else none); the tool still listens nowhere and connects "
                            "to --connect")


def local_endpoint(endpoint: str) -> str:
    """A gateway's listen endpoint as a tool on the same host reaches it (0.0.0.0 → 127.0.0.1)."""
    proto, _, address = endpoint.partition("/")
    host, sep, port = address.rpartition(":")
    if sep and host in WILDCARD_HOSTS:
        return f"{proto}/{WILDCARD_HOSTS[host]}:{port}"
    return endpoint


def resolve_target(args: argparse.Namespace) -> Target:
    """Command line over config file over defaults."""
    settings = read_config_telemetry(args.config) if args.config else None
    if args.connect:
        connect = tuple(args.connect)
    elif settings is not None:
        # the gateway's own listeners, then whatever router it connects to
        connect = tuple(dict.fromkeys([local_endpoint(e) for e in settings.listen] + list(settings.connect)))
        if not connect:
            raise UserError(f"{args.config}: telemetry: neither listen nor connect endpoints to reach "
                            f"the gateway; give --connect")
    else:
        connect = (DEFAULT_ENDPOINT,)
    return Target(
        connect=connect,
        mode=args.mode or "peer",
        multicast_scouting=bool(args.scout),
        key_prefix=args.prefix or (settings.key_prefix if settings else "dbw"),
        vehicle_id=args.vehicle or (settings.vehicle_id if settings else "sim"),
        zenoh_config=args.zenoh_config or (settings.zenoh_config if settings else None),
    )


def open_tool_session(target: Target):
    """A Zenoh session that listens nowhere and connects to the target's endpoints."""
    from dbw_gateway.telemetry.zenoh_session import open_session
    return open_session(target.mode, [], target.connect, target.multicast_scouting, target.zenoh_config,
                        own_endpoints=True)


# ------------------------------------------------------------------------------ reading records


class RecordDecoder:
    """Decode payloads; refuse an unknown major version with one line (once per version), count it."""

    def __init__(self, tool: str, err: TextIO | None = None) -> None:
        self.tool = tool
        self.err = err or sys.stderr
        self.refused = 0
        self.malformed = 0
        self._told: set[str] = set()

    def decode(self, key: str, payload: bytes) -> dict[str, Any] | None:
        try:
            return schema.decode(payload)
        except schema.UnknownMajorVersion as exc:
            self.refused += 1
            self._tell(f"refused:{exc.version}", f"{key}: {exc} (refusing these records)")
        except schema.SchemaError as exc:
            self.malformed += 1
            self._tell(f"malformed:{key}", f"{key}: not a telemetry record: {exc} (skipping such payloads)")
        return None

    def _tell(self, topic: str, message: str) -> None:
        if topic not in self._told:
            self._told.add(topic)
            print(f"{self.tool}: {message}", file=self.err, flush=True)


@dataclass
class StreamState:
    session: str
    last_seq: int
    received: int = 1


@dataclass
class SeqTracker:
    """Loss and restart detection from (session, seq) per key.

    Within one session, seq must grow by one: a jump is a gap (records lost), a step back or a
    repeat is out of order. A new session id is a gateway restart, reported as such, not as a gap.
    """

    streams: dict[str, StreamState] = field(default_factory=dict)
    gaps: int = 0
    missing: int = 0
    restarts: int = 0
    missed_after_restart: int = 0
    out_of_order: int = 0

    def observe(self, key: str, record: dict[str, Any]) -> str | None:
        """Update with one record; return a human sentence when something is worth reporting."""
        session, seq = record["session"], record["seq"]
        state = self.streams.get(key)
        if state is None:
            self.streams[key] = StreamState(session, seq)
            return None
        if session != state.session:
            self.restarts += 1
            self.missed_after_restart += seq
            old = state.session
            self.streams[key] = StreamState(session, seq)
            note = f", its first {seq} record(s) missed" if seq else ""
            return f"RESTART {key}: gateway session {old} -> {session} (seq restarts at {seq}{note})"
        state.received += 1
        expected = state.last_seq + 1
        if seq == expected:
            state.last_seq = seq
            return None
        if seq > expected:
            lost = seq - expected
            self.gaps += 1
            self.missing += lost
            state.last_seq = seq
            return f"GAP {key}: seq {expected - 1} -> {seq}, {lost} record(s) missing"
        self.out_of_order += 1
        return f"OUT OF ORDER {key}: seq {seq} after {state.last_seq}"

    def summary(self) -> str:
        return (f"gaps {self.gaps} ({self.missing} records missing), restarts {self.restarts}"
                + (f" ({self.missed_after_restart} missed after restarts)" if self.missed_after_restart else "")
                + (f", out of order {self.out_of_order}" if self.out_of_order else ""))


# --------------------------------------------------------------------------------- receive loop


@dataclass
class Received:
    key: str
    record: dict[str, Any]
    recv_unix: float


class Subscription:
    """A Zenoh subscriber feeding a queue, read in the main thread so Ctrl-C is seen at once."""

    POLL_S = 0.1

    def __init__(self, session: Any, key_expr: str, decoder: RecordDecoder) -> None:
        self.key_expr = key_expr
        self.decoder = decoder
        self.samples: queue.SimpleQueue[tuple[str, bytes, float]] = queue.SimpleQueue()
        self._subscriber = session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        self.samples.put((str(sample.key_expr), sample.payload.to_bytes(), time.time()))

    def records(self, duration: float | None = None, count: int | None = None,
                idle: Callable[[], None] | None = None) -> Iterator[Received]:
        """Decoded records until `count` accepted or `duration` seconds passed (None = forever).

        `idle` runs at least every POLL_S (flushing, refreshing a table) even when nothing arrives.
        """
        deadline = None if duration is None else time.monotonic() + duration
        accepted = 0
        while count is None or accepted < count:
            timeout = self.POLL_S
            if deadline is not None:
                timeout = min(timeout, deadline - time.monotonic())
                if timeout <= 0:
                    return
            try:
                key, payload, recv_unix = self.samples.get(timeout=timeout)
            except queue.Empty:
                if idle:
                    idle()
                continue
            record = self.decoder.decode(key, payload)
            if idle:
                idle()
            if record is None:
                continue
            accepted += 1
            yield Received(key, record, recv_unix)

    def close(self) -> None:
        with contextlib.suppress(Exception):   # the session may already be closed
            self._subscriber.undeclare()


# How long a tool waits for its Zenoh session to close (after Ctrl-C or the end of its run) before it
# exits anyway; the operating system closes the sockets with the process.
CLOSE_WAIT_S = 5.0


def close_session(tool: str, session: Any, subscription: Subscription | None = None,
                  err: TextIO | None = None) -> bool:
    """Undeclare and close in a daemon thread, waiting at most CLOSE_WAIT_S; False when it ran out.

    Why: a close waits on the other side of the session's links, and a tool the user stopped must end
    even when that side does not answer in time. A second Ctrl-C during the wait ends it at once (when
    the caller holds StopOnSignals over the close).
    """
    def close() -> None:
        if subscription is not None:
            subscription.close()
        with contextlib.suppress(Exception):   # the session may already be closed
            session.close()

    thread = threading.Thread(target=close, name=f"{tool}-zenoh-close", daemon=True)
    thread.start()
    with contextlib.suppress(KeyboardInterrupt):
        thread.join(CLOSE_WAIT_S)
    if thread.is_alive():
        print(f"{tool}: the Zenoh session did not close within {CLOSE_WAIT_S:g} s; exiting without it",
              file=err or sys.stderr, flush=True)
        return False
    return True


def add_run_args(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("run length (default: until Ctrl-C)")
    group.add_argument("--duration", type=positive_float, metavar="S", help="stop after S seconds")
    group.add_argument("--count", type=positive_int, metavar="N", help="stop after N records")


def connect_endpoint(text: str) -> str:
    """--connect: a Zenoh endpoint PROTOCOL/HOST:PORT, checked before Zenoh sees it."""
    from dbw_gateway.telemetry.settings import endpoint_problem

    problem = endpoint_problem(text.strip())
    if problem is not None:
        raise argparse.ArgumentTypeError(f"{text!r}: {problem}")
    return text.strip()


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def field_list(text: str) -> tuple[str, ...]:
    fields = tuple(f.strip() for f in text.split(",") if f.strip())
    if not fields:
        raise argparse.ArgumentTypeError("expected a comma-separated list of field names")
    return fields


class StopOnSignals:
    """While the block runs, SIGINT and SIGTERM raise KeyboardInterrupt in the main thread.

    Ctrl-C, `kill` and a script's `kill -INT $pid` then end a tool the same way: files flushed, the
    session closed, the summary printed. SIGINT is taken explicitly, as candump does, because a shell
    starts a script's background job with SIGINT ignored, the ignore survives exec, and Python then
    installs no Ctrl-C handler of its own: such a recorder would ignore `kill -INT` for ever.
    SIGHUP is left alone, so `nohup` still works.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __enter__(self) -> StopOnSignals:
        self._previous: dict[int, Any] = {}
        with contextlib.suppress(ValueError):   # not the main thread (a tool run inside a test)
            for signum in self.SIGNALS:
                self._previous[signum] = signal.signal(signum, self._raise)
        return self

    @staticmethod
    def _raise(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    def __exit__(self, *exc_info: object) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous)


def silence_broken_stdout(out: TextIO) -> None:
    """The reader of our stdout went away (`| head`): stop writing there, without a traceback at exit."""
    if out is sys.stdout:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


def tool_main(name: str, configure: Callable[[argparse.ArgumentParser], None],
              run: Callable[[argparse.Namespace], int], argv: Sequence[str] | None = None) -> int:
    """`python -m dbw_gateway.tools.<name>`: parse, run, a UserError is one line and exit 2."""
    from dbw_gateway.cli import DefaultsHelpFormatter, OneLineErrorParser  # the same rules as dbw-gateway's

    parser = OneLineErrorParser(prog=f"python -m dbw_gateway.tools.{name}", formatter_class=DefaultsHelpFormatter)
    configure(parser)
    args = parser.parse_args(argv)
    try:
        return int(run(args) or 0)
    except UserError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return 130
