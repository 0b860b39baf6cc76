"""`record`: write the gateway's telemetry to CSV or JSON Lines, rotating, never hiding a loss.

    python -m dbw_gateway.tools.record -o run.jsonl                       # every key into one file
    python -m dbw_gateway.tools.record -o run.csv --rotate-mb 50          # run-000.csv, run-001.csv, ...
    python -m dbw_gateway.tools.record -o run.csv --rotate-s 600 --key cycle

Files are flushed (and fsync'ed) at least every FLUSH_S, so a crash of the recorder or of the
machine loses at most the last second. A jump in a key's `seq` is a gap: it is reported on
stderr as it happens and counted in the summary. A new gateway session id is a restart and is
reported as one, not as a gap. CSV gets one file per key leaf: `run.csv` for cycle records,
`run.status.csv` for the status, with the documented columns (docs/telemetry.md) first.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import os
import sys
import time
from pathlib import Path
from typing import Any, TextIO

from dbw_gateway.errors import UserError
from dbw_gateway.telemetry import schema

from . import common

FLUSH_S = 0.5          # flush + fsync period: what a crash can lose is at most this (plus one record)
SUFFIX_FORMATS = {".csv": "csv", ".jsonl": "jsonl", ".ndjson": "jsonl", ".json": "jsonl"}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.description = "Record the gateway's telemetry to CSV or JSON Lines, with rotation and gap detection."
    parser.add_argument("-o", "--output", type=Path, required=True, metavar="FILE",
                        help="output file; .csv or .jsonl (or give --format)")
    parser.add_argument("--format", choices=("csv", "jsonl"), help="default: from the file suffix")
    parser.add_argument("--key", metavar="EXPR",
                        help="key expression or leaf under <prefix>/<vehicle>/gateway (default: **)")
    parser.add_argument("--rotate-mb", type=common.positive_float, metavar="MB",
                        help="start a new file after this many megabytes (10^6 bytes)")
    parser.add_argument("--rotate-s", type=common.positive_float, metavar="S",
                        help="start a new file after this many seconds")
    parser.add_argument("--overwrite", action="store_true", help="replace existing output files")
    common.add_run_args(parser)
    common.add_connection_args(parser)
    parser.set_defaults(func=run)


class RotatingFile:
    """A text file that becomes `stem-000.ext`, `stem-001.ext`, … when rotation is on.

    Rotation happens only between records, so every file is complete and readable on its own.
    """

    def __init__(self, path: Path, rotate_bytes: int | None, rotate_s: float | None, overwrite: bool,
                 header: str = "") -> None:
        self.path = path
        self.rotate_bytes = rotate_bytes
        self.rotate_s = rotate_s
        self.overwrite = overwrite
        self.header = header
        self.paths: list[Path] = []
        self._fh: TextIO | None = None
        self._bytes = 0
        self._opened = 0.0
        self._dirty = False

    @property
    def rotating(self) -> bool:
        return self.rotate_bytes is not None or self.rotate_s is not None

    def _next_path(self) -> Path:
        return rotated_path(self.path, len(self.paths)) if self.rotating else self.path

    def _open(self) -> None:
        path = self._next_path()
        try:
            self._fh = path.open("w" if self.overwrite else "x", newline="")
        except FileExistsError:
            raise UserError(f"{path}: exists (give --overwrite or another --output)") from None
        except OSError as exc:
            raise UserError(f"{path}: cannot create: {exc.strerror}") from None
        self.paths.append(path)
        self._bytes = 0
        self._opened = time.monotonic()
        if self.header:
            self._write(self.header)

    def _due(self) -> bool:
        if self.rotate_bytes is not None and self._bytes >= self.rotate_bytes:
            return True
        return self.rotate_s is not None and time.monotonic() - self._opened >= self.rotate_s

    def write(self, text: str) -> None:
        if self._fh is None:
            self._open()
        elif self._due():
            self._close_current()
            self._open()
        self._write(text)

    def _write(self, text: str) -> None:
        assert self._fh is not None
        self._fh.write(text)
        self._bytes += len(text.encode())
        self._dirty = True

    def flush(self) -> None:
        if self._fh is not None and self._dirty:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._dirty = False

    def _close_current(self) -> None:
        if self._fh is not None:
            self.flush()
            self._fh.close()
            self._fh = None

    def close(self) -> None:
        self._close_current()


def rotated_path(path: Path, index: int) -> Path:
    return path.with_name(f"{path.stem}-{index:03d}{path.suffix}")


def csv_path_for(path: Path, leaf: str) -> Path:
    """`run.csv` holds the cycle records; any other key leaf goes beside it: `run.status.csv`."""
    return path if leaf == "cycle" else path.with_name(f"{path.stem}.{leaf}{path.suffix}")


def refuse_existing(path: Path, fmt: str, rotating: bool) -> None:
    """Fail before connecting rather than overwrite a recording or die on the first record."""
    candidates = [path] if fmt == "jsonl" else [csv_path_for(path, "cycle"), csv_path_for(path, "status")]
    for candidate in candidates:
        first = rotated_path(candidate, 0) if rotating else candidate
        if first.exists():
            raise UserError(f"{first}: exists (give --overwrite or another --output)")


def csv_cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, (dict, list)):
        return json.dumps(value, separators=(",", ":"))
    return str(value)


class CsvSink:
    """One CSV per key leaf; columns fixed by the first record (documented order, then extras)."""

    def __init__(self, path: Path, rotate_bytes: int | None, rotate_s: float | None, overwrite: bool,
                 err: TextIO) -> None:
        self.path = path
        self.rotate = (rotate_bytes, rotate_s, overwrite)
        self.err = err
        self.files: dict[str, tuple[RotatingFile, tuple[str, ...]]] = {}
        self.fields_dropped: set[str] = set()

    def _file_for(self, key: str, record: dict[str, Any]) -> tuple[RotatingFile, tuple[str, ...]]:
        leaf = key.rsplit("/", 1)[-1]
        if leaf not in self.files:
            documented = schema.columns_for(leaf)
            columns = ("recv_unix", "key") + documented + tuple(k for k in record if k not in documented)
            path = csv_path_for(self.path, leaf)
            self.files[leaf] = (RotatingFile(path, *self.rotate, header=self._row(columns)), columns)
        return self.files[leaf]

    @staticmethod
    def _row(cells: tuple[Any, ...] | list[Any]) -> str:
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow(cells)
        return buf.getvalue()

    def write(self, key: str, record: dict[str, Any], recv_unix: float) -> None:
        rotating, columns = self._file_for(key, record)
        extra = set(record) - set(columns)
        if extra - self.fields_dropped:
            new = sorted(extra - self.fields_dropped)
            self.fields_dropped.update(new)
            print(f"record: {key}: field(s) {', '.join(new)} not in this CSV's columns (fixed by the first "
                  f"record) are not written; use JSON Lines to keep every field", file=self.err, flush=True)
        values = {"recv_unix": recv_unix, "key": key, **record}
        rotating.write(self._row([csv_cell(values.get(c)) for c in columns]))

    def all_files(self) -> list[RotatingFile]:
        return [f for f, _ in self.files.values()]


class JsonlSink:
    """Every key into one JSON Lines file: {"key", "recv_unix", …the record…} per line."""

    def __init__(self, path: Path, rotate_bytes: int | None, rotate_s: float | None, overwrite: bool) -> None:
        self.file = RotatingFile(path, rotate_bytes, rotate_s, overwrite)

    def write(self, key: str, record: dict[str, Any], recv_unix: float) -> None:
        line = json.dumps({"key": key, "recv_unix": recv_unix, **record}, separators=(",", ":"))
        self.file.write(line + "\n")

    def all_files(self) -> list[RotatingFile]:
        return [self.file]


def output_format(args: argparse.Namespace) -> str:
    if args.format:
        return args.format
    fmt = SUFFIX_FORMATS.get(args.output.suffix.lower())
    if fmt is None:
        raise UserError(f"{args.output}: cannot tell the format from the suffix; use .csv or .jsonl, "
                        f"or give --format")
    return fmt


def run(args: argparse.Namespace, err: TextIO | None = None) -> int:
    err = err or sys.stderr
    target = common.resolve_target(args)
    key_expr = target.key(args.key, "**")
    rotate_bytes = int(args.rotate_mb * 1e6) if args.rotate_mb else None
    fmt = output_format(args)
    if not args.output.parent.is_dir():
        raise UserError(f"{args.output}: directory {args.output.parent} does not exist")
    if not args.overwrite:
        refuse_existing(args.output, fmt, rotate_bytes is not None or args.rotate_s is not None)
    sink: CsvSink | JsonlSink
    if fmt == "csv":
        sink = CsvSink(args.output, rotate_bytes, args.rotate_s, args.overwrite, err)
    else:
        sink = JsonlSink(args.output, rotate_bytes, args.rotate_s, args.overwrite)
    decoder = common.RecordDecoder("record", err)
    tracker = common.SeqTracker()
    per_key: dict[str, int] = {}
    next_flush = time.monotonic() + FLUSH_S

    def flush_if_due() -> None:
        nonlocal next_flush
        if time.monotonic() >= next_flush:
            next_flush = time.monotonic() + FLUSH_S
            for f in sink.all_files():
                f.flush()

    session = common.open_tool_session(target)
    subscription = common.Subscription(session, key_expr, decoder)
    with common.StopOnSignals():
        try:
            for item in subscription.records(args.duration, args.count, flush_if_due):
                event = tracker.observe(item.key, item.record)
                if event:
                    print(f"record: {event}", file=err, flush=True)
                sink.write(item.key, item.record, item.recv_unix)
                per_key[item.key] = per_key.get(item.key, 0) + 1
        except KeyboardInterrupt:
            pass
        finally:
            common.close_session("record", session, subscription, err)
            for f in sink.all_files():
                f.close()
    total = sum(per_key.values())
    files = [str(p) for f in sink.all_files() for p in f.paths]
    counts = ", ".join(f"{k.rsplit('/', 1)[-1]} {n}" for k, n in sorted(per_key.items()))
    print(f"record: {total} records ({counts or 'none'}) on {key_expr} -> {', '.join(files) or 'no file'}; "
          f"{tracker.summary()}"
          + (f"; refused {decoder.refused} of an unknown schema version" if decoder.refused else "")
          + (f"; malformed {decoder.malformed}" if decoder.malformed else ""),
          file=err, flush=True)
    return 1 if decoder.refused else 0


def main(argv: list[str] | None = None) -> int:
    return common.tool_main("record", configure, run, argv)


if __name__ == "__main__":
    sys.exit(main())
