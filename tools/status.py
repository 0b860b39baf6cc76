"""`status`: ask the gateway, once, how it is (its Zenoh queryable on `<base>/status`).

    python -m dbw_gateway.tools.status                    # human-readable
    python -m dbw_gateway.tools.status --json --timeout 5

Exit 0 with the answer; exit 1 with one clear line when no gateway answers within --timeout;
exit 1 when the answer is of a schema version this tool does not understand.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from typing import Any, TextIO

from . import common

QUERY_SLICE_S = 0.25   # re-ask while the session is still connecting (a router, a restarting gateway)


def configure(parser: argparse.ArgumentParser) -> None:
    parser.description = "Query the gateway's current status and config summary."
    parser.add_argument("--timeout", type=common.positive_float, default=3.0, metavar="S",
                        help="give up after S seconds without an answer (default 3)")
    parser.add_argument("--json", action="store_true", help="print the answer as JSON")
    common.add_connection_args(parser)
    parser.set_defaults(func=run)


def query_status(session: Any, key: str, timeout: float) -> list[tuple[str, bytes]]:
    """Replies (key, payload) from every gateway queryable on `key`, retrying until `timeout`."""
    deadline = time.monotonic() + timeout
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            return []
        started = time.monotonic()
        replies = []
        for reply in session.get(key, timeout=min(max(left, 0.01), 1.0)):
            if reply.ok is not None:
                replies.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
        if replies:
            return replies
        # no queryable known yet: the get returned at once; wait a little before asking again
        time.sleep(max(0.0, QUERY_SLICE_S - (time.monotonic() - started)))


def format_status(key: str, record: dict[str, Any]) -> str:
    lines = [f"{key}  (schema {record.get('v')}, session {record.get('session')})"]
    config = record.get("config")
    for name, value in record.items():
        if name in ("v", "session", "seq", "config"):
            continue
        if name == "uptime_s" and isinstance(value, (int, float)):
            lines.append(f"  {name:<18} {value:.1f}")
        elif isinstance(value, float) and math.isfinite(value):
            lines.append(f"  {name:<18} {value:.6g}")
        elif isinstance(value, (dict, list)):
            lines.append(f"  {name:<18} {json.dumps(value, separators=(',', ':'))}")
        else:
            lines.append(f"  {name:<18} {value}")
    if isinstance(config, dict):
        lines.append("  config")
        for section, value in config.items():
            lines.append(f"    {section:<16} {json.dumps(value, separators=(',', ':'))}")
    return "\n".join(lines)


def run(args: argparse.Namespace, out: TextIO | None = None, err: TextIO | None = None) -> int:
    out = out or sys.stdout
    err = err or sys.stderr
    target = common.resolve_target(args)
    key = f"{target.base_key}/status"
    decoder = common.RecordDecoder("status", err)
    session = common.open_tool_session(target)
    try:
        replies = query_status(session, key, args.timeout)
    except KeyboardInterrupt:
        replies = []
    finally:
        common.close_session("status", session, err=err)
    if not replies:
        print(f"status: no gateway answered on {key} within {args.timeout:g} s "
              f"(connect {', '.join(target.connect)}); is `dbw-gateway run` up with telemetry enabled?",
              file=err, flush=True)
        return 1
    answered = 0
    for reply_key, payload in replies:
        record = decoder.decode(reply_key, payload)
        if record is None:
            continue
        answered += 1
        if args.json:
            out.write(json.dumps({"key": reply_key, **record}) + "\n")
        else:
            out.write(format_status(reply_key, record) + "\n")
    out.flush()
    return 0 if answered else 1


def main(argv: list[str] | None = None) -> int:
    return common.tool_main("status", configure, run, argv)


if __name__ == "__main__":
    sys.exit(main())
