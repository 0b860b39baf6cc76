"""Reading the frames of a CAN log with python-can's `LogReader`, and refusing a cut or corrupt one.

python-can picks the reader by suffix (.blf, .asc, candump .log, .trc, .csv, .mf4 with asammdf; any
of them gzipped as .gz). What python-can leaves to the caller is done here:

* channel identity: a frame's channel is a number (ASC/BLF store 1-based and give back 0-based; TRC
  gives back what it stored, 1-based, so 1 is subtracted) or, in a candump log, an interface name.
  "can1"/"vcan1" are channel 1 (python-can's `channel2int`); any other name (`planner`, `vehicle`)
  stays a name, so two named interfaces are never merged into one channel. A format without channels
  (CSV) is one channel, 0.
* time: every reader gives wall-clock stamps (seconds since 1970); python-can's ASC reader is asked
  for absolute ones (its default counts from the trigger block's start), to the header's 1 ms.
* integrity: a reader exception, a BLF whose header gives another size or object count than the file
  has, an ASC without its `End TriggerBlock`, a text log whose last line is cut, or a TRC line
  python-can could not parse: each is one `UserError` line saying how many frames were read.
"""

from __future__ import annotations

import gc
import logging
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import can
from can.util import channel2int

from ..errors import UserError

LOG_SUFFIXES = (".blf", ".asc", ".log", ".csv", ".trc", ".mf4")
TEXT_SUFFIXES = (".asc", ".log", ".csv", ".trc")
# readers that give back the 1-based channel number they stored (python-can's ASC and BLF readers
# subtract the 1 their writers added; its TRC reader does not)
ONE_BASED_READERS = (".trc",)

ChannelKey = int | str


@dataclass
class LogFrames:
    """The data frames of one log, each with its channel key (same order)."""

    path: Path
    frames: list[can.Message]
    channels: list[ChannelKey]
    problem: str | None = None       # set when the log was accepted despite being cut (accept_truncated)


def log_suffix(path: str | Path) -> str:
    """The format suffix of `path` (".blf" for both x.blf and x.blf.gz), or "" when unknown."""
    suffixes = [s.lower() for s in Path(path).suffixes]
    if suffixes and suffixes[-1] == ".gz":
        suffixes = suffixes[:-1]
    return suffixes[-1] if suffixes and suffixes[-1] in LOG_SUFFIXES else ""


def channel_key(message: can.Message, suffix: str) -> ChannelKey:
    """The channel a frame was logged on: a 0-based number, or an interface name no number is in."""
    channel = message.channel
    if channel is None:
        return 0
    if isinstance(channel, int):
        return channel - 1 if suffix in ONE_BASED_READERS else channel
    number = channel2int(channel)
    return str(channel) if number is None else number


def sorted_channels(channels) -> list[ChannelKey]:
    """Numbers first (ascending), then names (alphabetical)."""
    return sorted(set(channels), key=lambda c: (isinstance(c, str), str(c) if isinstance(c, str) else c))


class _Warnings(logging.Handler):
    """Collects the warnings a python-can reader logs for lines it skipped (TRC: 'Failed to parse')."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.messages.append(record.getMessage())


def read_log_frames(path: str | Path, accept_truncated: bool = False) -> LogFrames:
    """The data frames of a log file; one-line `UserError` if it is missing, unreadable, cut or empty.

    With `accept_truncated`, a log cut short is kept (the frames read so far) and `problem` says why.
    """
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: log file not found")
    suffix = log_suffix(path)
    if not suffix:
        raise UserError(f"{path}: unknown log format (use one of {', '.join(LOG_SUFFIXES)}, optionally .gz)")
    frames: list[can.Message] = []
    objects = 0
    warnings = _Warnings()
    can_logger = logging.getLogger("can")
    can_logger.addHandler(warnings)
    hook = sys.unraisablehook
    sys.unraisablehook = lambda _unraisable: None   # asammdf's __del__ on a file it could not open
    reader = None
    try:
        # ASC: absolute times (its header's date + the offsets), like every other format gives
        options = {"relative_timestamp": False} if suffix == ".asc" else {}
        reader = can.LogReader(str(path), **options)
        for message in reader:
            objects += 1
            if not message.is_error_frame and not message.is_remote_frame:
                frames.append(message)
    except NotImplementedError as exc:   # python-can without asammdf, for .mf4
        raise UserError(f"{path}: reading {suffix} needs asammdf (pip install asammdf): "
                        f"{str(exc).splitlines()[0]}") from None
    except Exception as exc:  # each reader raises its own types on corrupt input
        detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise UserError(f"{path}: corrupt or truncated log: read {len(frames)} frames, then: {detail}") from None
    finally:
        if reader is not None:
            reader.stop()
        can_logger.removeHandler(warnings)
        gc.collect()   # while the hook is silenced
        sys.unraisablehook = hook
    problem = _integrity_problem(path, suffix, reader, objects, warnings.messages)
    if problem is not None and not accept_truncated:
        raise UserError(f"{path}: truncated or corrupt log: read {len(frames)} frames, then {problem} "
                        f"(dataset --accept-truncated uses the frames read)")
    if not frames:
        raise UserError(f"{path}: log holds no CAN data frames")
    return LogFrames(path, frames, [channel_key(m, suffix) for m in frames], problem)


def _integrity_problem(path: Path, suffix: str, reader, objects: int, warnings: list[str]) -> str | None:
    """Why the log looks cut or damaged, or None."""
    if warnings:
        return f"{len(warnings)} line(s) python-can could not parse (first: {warnings[0]})"
    gzipped = path.suffix.lower() == ".gz"
    if suffix == ".blf" and not gzipped:
        declared = getattr(reader, "file_size", None)
        count = getattr(reader, "object_count", None)
        actual = os.path.getsize(path)
        if declared is not None and declared != actual:
            return (f"the header gives {declared} bytes, the file has {actual} "
                    f"({'cut short' if actual < declared else 'not closed by its writer'})")
        if count is not None and count != objects:
            return f"the header gives {count} objects, {objects} were read"
    if suffix in TEXT_SUFFIXES and not gzipped:
        with path.open("rb") as handle:
            handle.seek(0, os.SEEK_END)
            size = handle.tell()
            handle.seek(max(0, size - 200))
            tail = handle.read()
        if size and not tail.endswith(b"\n"):
            return "its last line is cut"
        if suffix == ".asc" and b"end triggerblock" not in tail.lower() and _has_trigger_block(path):
            return "no 'End TriggerBlock' at its end"
    return None


def _has_trigger_block(path: Path) -> bool:
    """An ASC file that opens a trigger block (python-can's, CANoe's) must close it."""
    with path.open("rb") as handle:
        return b"begin triggerblock" in handle.read(4096).lower()
