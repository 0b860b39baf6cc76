"""`echo`: print the gateway's telemetry live, as lines or as a compact refreshing table.

    python -m dbw_gateway.tools.echo                          # every record under dbw/sim/gateway/**
    python -m dbw_gateway.tools.echo --key cycle --fields u2,u,mode,reason --deg
    python -m dbw_gateway.tools.echo --table                  # latest record per key, refreshed 4×/s
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any, TextIO

from . import common

# Fields holding steering-wheel angles (rad) or rates (rad/s): shown in deg(/s) with --deg.
ANGLE_FIELDS = frozenset({"u2", "e_hat", "u1", "u", "angle", "yaw_rate_desired"})
HIDDEN_BY_DEFAULT = frozenset({"v", "session", "seq"})
TABLE_DEFAULTS = {
    "cycle": ("seq", "t", "u2", "e_hat", "u1", "u", "mode", "reason", "gain", "angle", "speed", "latency_s"),
    "status": ("seq", "uptime_s", "frames_in", "frames_out", "frames_forwarded", "frames_bad", "drops",
               "model_id"),
}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.description = "Print the gateway's telemetry records live."
    parser.add_argument("--key", metavar="EXPR",
                        help="Zenoh key expression; a bare leaf (cycle, status) is taken under "
                             "<prefix>/<vehicle>/gateway (default: **, every key)")
    parser.add_argument("--fields", type=common.field_list, metavar="A,B,..",
                        help="only these fields (default: all but the envelope)")
    out = parser.add_mutually_exclusive_group()
    out.add_argument("--table", action="store_true", help="a compact table of the latest record per key")
    out.add_argument("--json", action="store_true", help="one JSON object per line (key added)")
    parser.add_argument("--deg", action="store_true", help="show angles in degrees (deg/s for rates)")
    parser.add_argument("--refresh", type=common.positive_float, default=4.0, metavar="HZ",
                        help="table refresh rate (default 4)")
    common.add_run_args(parser)
    common.add_connection_args(parser)
    parser.set_defaults(func=run)


def format_value(name: str, value: Any, degrees: bool) -> str:
    if isinstance(value, bool) or value is None:
        return json.dumps(value)
    if isinstance(value, float):
        if degrees and name in ANGLE_FIELDS:
            value = math.degrees(value)
        return f"{value:.6g}"
    if isinstance(value, (dict, list)):
        return json.dumps(value, separators=(",", ":"))
    return str(value)


def select(record: dict[str, Any], fields: tuple[str, ...] | None) -> list[tuple[str, Any]]:
    if fields:
        return [(f, record.get(f)) for f in fields]
    return [(k, v) for k, v in record.items() if k not in HIDDEN_BY_DEFAULT]


def format_line(key: str, record: dict[str, Any], fields: tuple[str, ...] | None, degrees: bool) -> str:
    parts = [f"{key} #{record['seq']}"]
    parts += [f"{name}={format_value(name, value, degrees)}" for name, value in select(record, fields)]
    return " ".join(parts)


class Table:
    """The latest record per key as one header + one value row each; redrawn in place on a tty."""

    def __init__(self, out: TextIO, fields: tuple[str, ...] | None, degrees: bool, period_s: float) -> None:
        self.out = out
        self.fields = fields
        self.degrees = degrees
        self.period_s = period_s
        self.latest: dict[str, dict[str, Any]] = {}
        self.counts: dict[str, int] = {}
        self._next = 0.0

    def update(self, key: str, record: dict[str, Any]) -> None:
        self.latest[key] = record
        self.counts[key] = self.counts.get(key, 0) + 1

    def maybe_draw(self) -> None:
        now = time.monotonic()
        if now >= self._next and self.latest:
            self._next = now + self.period_s
            self.draw()

    def draw(self) -> None:
        lines = []
        for key in sorted(self.latest):
            record = self.latest[key]
            leaf = key.rsplit("/", 1)[-1]
            fields = self.fields or TABLE_DEFAULTS.get(leaf) or tuple(
                k for k in record if k not in HIDDEN_BY_DEFAULT)
            cells = [(f, format_value(f, record.get(f), self.degrees)) for f in fields]
            widths = [max(len(f), len(v)) for f, v in cells]
            lines.append(f"{key}  ({self.counts[key]} records, session {record.get('session')})")
            lines.append("  " + " ".join(f.rjust(w) for (f, _), w in zip(cells, widths, strict=True)))
            lines.append("  " + " ".join(v.rjust(w) for (_, v), w in zip(cells, widths, strict=True)))
        if self.out.isatty():
            self.out.write("\x1b[H\x1b[2J")   # home + clear: redraw in place
        self.out.write("\n".join(lines) + "\n")
        self.out.flush()


def run(args: argparse.Namespace, out: TextIO | None = None, err: TextIO | None = None) -> int:
    out = out or sys.stdout
    err = err or sys.stderr
    target = common.resolve_target(args)
    key_expr = target.key(args.key, "**")
    decoder = common.RecordDecoder("echo", err)
    tracker = common.SeqTracker()
    table = Table(out, args.fields, args.deg, 1.0 / args.refresh) if args.table else None
    session = common.open_tool_session(target)
    subscription = common.Subscription(session, key_expr, decoder)
    received = 0
    with common.StopOnSignals():
        try:
            idle = table.maybe_draw if table else None
            for item in subscription.records(args.duration, args.count, idle):
                received += 1
                event = tracker.observe(item.key, item.record)
                if event:
                    print(f"echo: {event}", file=err, flush=True)
                if table:
                    table.update(item.key, item.record)
                elif args.json:
                    out.write(json.dumps({"key": item.key, **item.record}, separators=(",", ":")) + "\n")
                    out.flush()
                else:
                    out.write(format_line(item.key, item.record, args.fields, args.deg) + "\n")
                    out.flush()
        except KeyboardInterrupt:
            pass
        except BrokenPipeError:
            common.silence_broken_stdout(out)
            table = None
        finally:
            common.close_session("echo", session, subscription, err)
    if table:
        table.draw()
    print(f"echo: {received} records on {key_expr}; {tracker.summary()}"
          + (f"; refused {decoder.refused} of an unknown schema version" if decoder.refused else ""),
          file=err, flush=True)
    return 1 if decoder.refused else 0


def main(argv: list[str] | None = None) -> int:
    return common.tool_main("echo", configure, run, argv)


if __name__ == "__main__":
    sys.exit(main())
