"""`dbw-gateway dataset`: CAN logs → one aligned table at period T (.npz, optionally .csv)."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from ..errors import UserError
from .carconfig import DEFAULT_LOG_CHANNELS, load_learn_config
from .table import DEFAULT_MAX_AGE_S, DEFAULT_PERIOD_S


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "dataset", help="decode CAN logs into an aligned feature table (.npz/.csv)",
        description="Decode CAN logs through the DBC and the config's role map into one table sampled "
                    "at period T (latest-value sampling), with Table I's candidate features, the "
                    "planner command and the measured angle, in SI units.")
    parser.add_argument("logs", nargs="+", help="log files (.blf, .asc, candump .log, ...)")
    parser.add_argument("-c", "--config", required=True, help="gateway YAML config (buses, dbc, roles)")
    parser.add_argument("-o", "--output", required=True, help="output .npz")
    parser.add_argument("--csv", help="also write the table as CSV to this path")
    parser.add_argument("--period", type=float, default=DEFAULT_PERIOD_S, help="sample period T in s")
    parser.add_argument("--max-age", type=float, default=DEFAULT_MAX_AGE_S,
                        help="a row is valid only if every signal is at most this old (s)")
    parser.add_argument("--roles", help="comma-separated roles to decode (default: all in the config)")
    parser.add_argument("--planner-channel", type=log_channel, default=None, metavar="N|NAME",
                        help="log channel of the planner bus: a number (0-based, as python-can reads it) or "
                             "a candump interface name (default: the channel named 'planner' if the log "
                             f"has one, else {DEFAULT_LOG_CHANNELS['planner']})")
    parser.add_argument("--vehicle-channel", type=log_channel, default=None, metavar="N|NAME",
                        help="log channel of the vehicle bus (default: the channel named 'vehicle' if the "
                             f"log has one, else {DEFAULT_LOG_CHANNELS['vehicle']})")
    parser.add_argument("--accept-truncated", action="store_true",
                        help="use the frames of a log that was cut short (default: refuse it)")
    parser.set_defaults(func=run)
    return parser


def log_channel(text: str) -> int | str:
    """A channel option's value: a number, or an interface name (candump's can0 is channel 0)."""
    text = text.strip()
    if not text:
        raise argparse.ArgumentTypeError("empty channel (give a number or an interface name)")
    if text.isdigit():
        return int(text)
    if text.startswith("-") and text[1:].isdigit():
        raise argparse.ArgumentTypeError(f"{text}: a channel number is >= 0")
    return text


def run(args: argparse.Namespace) -> int:
    from .canlog import decode_log
    from .table import build_table

    output = Path(args.output)
    if output.suffix != ".npz":
        raise UserError(f"-o {output}: output must end in .npz")
    for option, value in (("--period", args.period), ("--max-age", args.max_age)):
        if not (math.isfinite(value) and value > 0):
            raise UserError(f"{option} must be > 0 s, got {value}")
    config = load_learn_config(args.config)
    roles = None
    if args.roles:
        roles = [r.strip() for r in args.roles.split(",") if r.strip()]
        for required in ("command_in", "measured_angle"):
            if required not in roles:
                roles.append(required)
    channels = {"planner": args.planner_channel, "vehicle": args.vehicle_channel}
    logs = [decode_log(path, config, roles=roles, channels=channels, accept_truncated=args.accept_truncated)
            for path in args.logs]
    table = build_table(logs, period_s=args.period, max_age_s=args.max_age)
    if table.info["valid_rows"] == 0:
        raise UserError(f"{args.logs[0]}: no row has every signal fresh within {args.max_age} s "
                        f"(check the rates or --max-age)")
    table.save_npz(output)
    if args.csv:
        table.save_csv(args.csv)
    print(json.dumps({"output": str(output), **{k: table.info[k] for k in ("rows", "valid_rows")},
                      "columns": sorted(table.columns),
                      "decode_errors": sum(entry["decode_errors"] for entry in table.info["logs"]),
                      "notes": sorted({n for entry in table.info["logs"] for n in entry["notes"]})}))
    return 0
