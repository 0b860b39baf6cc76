"""Logs of a run: CAN frames through python-can's writers (chosen by suffix) and a ground-truth CSV.

Frames carry WALL-CLOCK time stamps: the run's start (`log_start_s`, seconds since the Unix epoch; the
CLI's --log-start, default now) plus the simulated time, so candump, log2asc, Vector tools and
`dataset` all see a real date and the sim's time is the offset from the first frame. (The library
default, `log_start_s = 0`, keeps the bare simulated time for the evaluation's own logs.) One seed and one
--log-start give one log: python-can's ASC header would carry "now", `_StartStampedASCWriter` stamps it
with the log start instead.

Channels in a log: `VEHICLE_CHANNEL` (0) for frames on the vehicle bus (reports, the command the ECU
obeys), `PLANNER_CHANNEL` (1) for the planner's command u2. Writers that number channels from 1 (ASC,
BLF, TRC) store them as 1 and 2, candump as can0 and can1; `dbw_gateway.learn.logfile` gives back 0 and 1.
python-can's CSV has no channel column: a CSV log holds every planner frame and the vehicle bus's
frames except those whose ID the planner also sends (the gateway's command), which it could not tell
apart; `dataset` then reads the CSV as one channel.
"""

from __future__ import annotations

import copy
import csv
import time
from datetime import datetime, timezone
from pathlib import Path

import can

from ..errors import UserError

VEHICLE_CHANNEL = 0
PLANNER_CHANNEL = 1
SUPPORTED_SUFFIXES = (".blf", ".asc", ".log", ".csv", ".trc", ".mf4")
CHANNELLESS_SUFFIXES = (".csv",)     # python-can formats that store no channel
LOG_START_DIGITS = 3                 # the log start is rounded to 1 ms (an ASC header's resolution)


def check_log_suffix(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        raise UserError(f"--log {path}: log format {suffix or '(none)'} unknown "
                        f"(use one of {', '.join(SUPPORTED_SUFFIXES)})")
    return suffix


class _StartStampedASCWriter(can.ASCWriter):
    """ASC writer whose header date is the log's start, so the file depends only on the frames."""

    def __init__(self, path: Path, start: datetime) -> None:
        self._log_start = start
        super().__init__(path)

    def _format_header_datetime(self, dt: datetime) -> str:
        if not hasattr(self, "header_written"):     # the "date" line, written before any frame
            dt = self._log_start
        return super()._format_header_datetime(dt)


class SimCanLog:
    """The run's CAN log: each frame copied, stamped `log_start_s + sim time`, to a python-can writer."""

    def __init__(self, path: str | Path, log_start_s: float = 0.0) -> None:
        path = Path(path)
        suffix = check_log_suffix(path)
        if not path.parent.exists():
            raise UserError(f"--log {path}: directory {path.parent} does not exist")
        # whole milliseconds: the resolution of an ASC header's date, so .asc reads back the same times
        self.start_s = round(float(log_start_s), LOG_START_DIGITS)
        self.channelless = suffix in CHANNELLESS_SUFFIXES
        self._planner_ids: set[int] = set()
        if suffix == ".asc":
            # python-can's ASC header is local time; so is the start stamp (datetime.fromtimestamp)
            self.writer: can.Listener = _StartStampedASCWriter(path, datetime.fromtimestamp(self.start_s))
        else:
            try:
                self.writer = can.Logger(path)
            except NotImplementedError as exc:   # python-can without asammdf, for .mf4
                raise UserError(f"--log {path}: writing {suffix} needs asammdf (pip install asammdf): "
                                f"{str(exc).splitlines()[0]}") from None

    def on_message_received(self, msg: can.Message) -> None:
        if self.channelless:
            if msg.channel == PLANNER_CHANNEL:
                self._planner_ids.add(msg.arbitration_id)
            elif msg.arbitration_id in self._planner_ids:
                return
        stamped = copy.copy(msg)
        stamped.timestamp = self.start_s + msg.timestamp
        self.writer.on_message_received(stamped)

    def stop(self) -> None:
        self.writer.stop()


def parse_log_start(text: str) -> float:
    """--log-start: 'now', seconds since the epoch, or an ISO 8601 date (UTC unless it names a zone)."""
    text = text.strip()
    if text.lower() == "now":
        return time.time()
    try:
        return float(text)
    except ValueError:
        pass
    try:
        moment = datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        raise UserError(f"--log-start {text!r}: expected 'now', seconds since 1970 or an ISO date "
                        f"such as 2026-12-15T08:00:00Z") from None
    if moment.tzinfo is None:
        moment = moment.replace(tzinfo=timezone.utc)
    return moment.timestamp()


def open_can_log(path: str | Path, log_start_s: float = 0.0) -> SimCanLog:
    """The run's log writer for `path`, chosen by suffix (.blf, .asc, candump .log, .trc, .csv, .mf4)."""
    return SimCanLog(path, log_start_s)


TRAJECTORY_COLUMNS = ("t", "x", "y", "yaw", "speed", "s", "lateral_error", "heading_error", "u2", "u", "sw_angle_true",
                      "sw_angle_measured", "road_angle", "yaw_rate", "lat_accel", "torque", "ecu_enabled",
                      "ecu_timeout", "ecu_override", "grade")


def write_trajectory_csv(result, path: str | Path) -> None:
    """Ground truth per simulation step (SI units; angles of the steering wheel except road_angle)."""
    path = Path(path)
    if not path.parent.exists():
        raise UserError(f"{path}: directory {path.parent} does not exist")
    columns = [getattr(result, name) for name in TRAJECTORY_COLUMNS]
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(TRAJECTORY_COLUMNS)
        for row in zip(*columns, strict=True):
            writer.writerow([f"{float(v):.6g}" for v in row])
