"""`dbw-gateway record`: log the config's buses to a python-can format, and account for every drop.

Each bus gets its own python-can `Notifier` whose listener tags the frame with the bus's log channel
(vehicle 0, planner 1; see `carconfig`) and hands it to one `can.Logger` (format by suffix: .blf,
.asc, candump .log, …) under a lock. Works on any python-can interface (socketcan can0/vcan0,
virtual, remote). Nothing is dropped silently:

* rolling-counter gaps of the planner's steering command (the command_in message's COUNT signal,
  decoded with cantools), each missing value counted;
* rate gaps of every periodic message (the DBC's GenMsgCycleTime): a gap longer than 2.5 cycles
  counts round(gap / cycle) − 1 missing frames;
* listener errors (a frame the writer could not take);
* receive drops of the interface: for SocketCAN (can0, vcan0) the kernel's counters
  /sys/class/net/<if>/statistics/{rx_dropped, rx_over_errors, rx_fifo_errors} are read at start and
  end and the difference reported. The per-socket queue overflow (SO_RXQ_OVFL) is not exposed by
  python-can, and other interfaces (virtual, remote) have no drop counter; the summary says so, and
  the two checks above are what catch frames lost there.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import signal
import sys
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import can

from ..errors import UserError
from .carconfig import DEFAULT_LOG_CHANNELS
from .logfile import log_suffix

_log = logging.getLogger(__name__)

RECORD_SUFFIXES = (".blf", ".asc", ".log", ".trc", ".mf4", ".csv")
CHANNELLESS = (".csv",)     # python-can's CSV has no channel column
NO_FRAME_EXIT = 1           # the recording ran but holds nothing: a failure for scripts, not a usage error
RATE_GAP_CYCLES = 2.5      # a periodic frame later than this many cycles is a gap (jitter below it is not)
COUNTER_NAMES = ("COUNT", "COUNTER", "CNT", "ROLLING_COUNTER")


@dataclass
class ChannelStats:
    frames: int = 0
    by_id: dict[int, int] = field(default_factory=dict)


@dataclass
class DropStats:
    counter_gaps: int = 0           # gap events in the command rolling counter
    counter_missing: int = 0        # counter values skipped in total
    rate_gaps: dict[str, int] = field(default_factory=dict)        # message name -> gap events
    rate_missing: dict[str, int] = field(default_factory=dict)     # message name -> frames missing
    listener_errors: int = 0
    decode_errors: int = 0


INTERFACE_DROP_COUNTERS = ("rx_dropped", "rx_over_errors", "rx_fifo_errors")


def interface_drop_counters(interface: str, channel, sysfs_net: Path = Path("/sys/class/net")) -> dict | None:
    """The kernel's receive-drop counters of a SocketCAN interface, or None where none exist."""
    if interface != "socketcan":
        return None
    stats = sysfs_net / str(channel) / "statistics"
    values = {}
    for name in INTERFACE_DROP_COUNTERS:
        try:
            values[name] = int((stats / name).read_text().strip())
        except (OSError, ValueError):
            continue
    return values or None


class DropDetector:
    """Counter and rate checks on the frames of one log channel (thread-confined to its Notifier)."""

    def __init__(self, db, channel: int, command_message: str | None, drops: DropStats, lock: threading.Lock):
        self.drops = drops
        self.lock = lock
        self.channel = channel
        self.cycle = {}
        self.names = {}
        for message in db.messages:
            if message.cycle_time:
                self.cycle[message.frame_id] = message.cycle_time / 1000.0
                self.names[message.frame_id] = message.name
        self.last_seen: dict[int, float] = {}
        self.counter_message = None
        self.counter_signal = None
        self.counter_modulo = 0
        if command_message is not None:
            message = db.get_message_by_name(command_message)
            for signal_ in message.signals:
                if signal_.name.upper() in COUNTER_NAMES:
                    self.counter_message = message
                    self.counter_signal = signal_.name
                    self.counter_modulo = 1 << signal_.length
                    break
        self.last_counter: int | None = None

    def check(self, msg: can.Message) -> None:
        cycle = self.cycle.get(msg.arbitration_id)
        if cycle:
            last = self.last_seen.get(msg.arbitration_id)
            if last is not None and msg.timestamp - last > RATE_GAP_CYCLES * cycle:
                missing = max(1, round((msg.timestamp - last) / cycle) - 1)
                name = self.names[msg.arbitration_id]
                with self.lock:
                    self.drops.rate_gaps[name] = self.drops.rate_gaps.get(name, 0) + 1
                    self.drops.rate_missing[name] = self.drops.rate_missing.get(name, 0) + missing
            self.last_seen[msg.arbitration_id] = msg.timestamp
        if self.counter_message is not None and msg.arbitration_id == self.counter_message.frame_id:
            try:
                value = int(self.counter_message.decode(bytes(msg.data), decode_choices=False)[self.counter_signal])
            except Exception:
                with self.lock:
                    self.drops.decode_errors += 1
                return
            if self.last_counter is not None:
                step = (value - self.last_counter) % self.counter_modulo
                if step != 1:
                    with self.lock:
                        self.drops.counter_gaps += 1
                        self.drops.counter_missing += (step - 1) if step > 1 else 0
            self.last_counter = value


class _TaggingListener(can.Listener):
    """Stamps the log channel on a frame, checks it for drops and writes it to the shared logger."""

    def __init__(self, recorder: BusRecorder, channel: int, detector: DropDetector):
        self.recorder = recorder
        self.channel = channel
        self.detector = detector

    def on_message_received(self, msg: can.Message) -> None:
        msg.channel = self.channel
        self.recorder._write(self.channel, msg)
        self.detector.check(msg)

    def on_error(self, exc: Exception) -> None:
        with self.recorder.lock:
            self.recorder.drops.listener_errors += 1
        _log.error("record: receive error on channel %s: %s", self.channel, exc)


class BusRecorder:
    """Log `buses` ({log channel: bus}) to `path` until `stop()`; `summary()` accounts for every frame."""

    def __init__(self, buses: dict[int, can.BusABC], path: str | Path, db, command_channel: int,
                 command_message: str | None, max_frames: int | None = None,
                 interfaces: Mapping[int, tuple[str, object]] | None = None,
                 sysfs_net: Path = Path("/sys/class/net")):
        self.path = Path(path)
        if not self.path.parent.exists():
            raise UserError(f"{self.path}: directory {self.path.parent} does not exist")
        try:
            self.logger = can.Logger(str(self.path))
        except (ValueError, NotImplementedError) as exc:    # NotImplementedError: .mf4 without asammdf
            raise UserError(f"{self.path}: {str(exc).splitlines()[0]}") from None
        self.lock = threading.Lock()
        self.drops = DropStats()
        self.channels = {channel: ChannelStats() for channel in buses}
        self.max_frames = max_frames
        self.done = threading.Event()
        self.started = time.monotonic()
        self.stopped_at: float | None = None
        self.interfaces = dict(interfaces or {})
        self.sysfs_net = sysfs_net
        self.kernel_start = {ch: interface_drop_counters(i, c, sysfs_net) for ch, (i, c) in self.interfaces.items()}
        self.kernel_end: dict[int, dict | None] = {}
        self.notifiers = []
        for channel, bus in buses.items():
            detector = DropDetector(db, channel, command_message if channel == command_channel else None,
                                    self.drops, self.lock)
            self.notifiers.append(can.Notifier(bus, [_TaggingListener(self, channel, detector)], timeout=0.1))

    def _write(self, channel: int, msg: can.Message) -> None:
        with self.lock:
            if self.done.is_set():
                return
            try:
                self.logger.on_message_received(msg)
            except Exception as exc:
                self.drops.listener_errors += 1
                _log.error("record: could not write a frame: %s", exc)
                return
            stats = self.channels[channel]
            stats.frames += 1
            stats.by_id[msg.arbitration_id] = stats.by_id.get(msg.arbitration_id, 0) + 1
            if self.max_frames is not None and sum(s.frames for s in self.channels.values()) >= self.max_frames:
                self.done.set()

    def wait(self, duration_s: float | None) -> None:
        """Block until `duration_s` passed, `max_frames` were logged, or `stop()`."""
        self.done.wait(duration_s)

    def stop(self) -> None:
        for notifier in self.notifiers:
            notifier.stop(timeout=1.0)
        with self.lock:
            self.done.set()
            if self.stopped_at is None:
                self.stopped_at = time.monotonic()
                self.logger.stop()
                self.kernel_end = {ch: interface_drop_counters(i, c, self.sysfs_net)
                                   for ch, (i, c) in self.interfaces.items()}

    def summary(self, names: dict[int, str] | None = None) -> dict:
        names = names or {}
        end = self.stopped_at if self.stopped_at is not None else time.monotonic()
        return {
            "path": str(self.path),
            "duration_s": round(end - self.started, 3),
            "frames": self.frames_total(),
            "channels": {str(ch): {"frames": s.frames,
                                   "by_message": {names.get(i, hex(i)): n for i, n in sorted(s.by_id.items())}}
                         for ch, s in self.channels.items()},
            "drops": {"counter_gaps": self.drops.counter_gaps, "counter_missing": self.drops.counter_missing,
                      "rate_gaps": self.drops.rate_gaps, "rate_missing": self.drops.rate_missing,
                      "listener_errors": self.drops.listener_errors, "decode_errors": self.drops.decode_errors,
                      "interface": self._kernel_drops()},
            # nothing seen proves nothing: a recording without a frame is never lossless
            "lossless": (self.frames_total() > 0 and self.drops.counter_missing == 0 and not self.drops.rate_missing
                         and self.drops.listener_errors == 0 and not self._kernel_dropped()),
        }

    def frames_total(self) -> int:
        return sum(s.frames for s in self.channels.values())

    def _kernel_drops(self) -> dict:
        out: dict[str, object] = {}
        for channel, (interface, name) in self.interfaces.items():
            start, end = self.kernel_start.get(channel), self.kernel_end.get(channel)
            if start is None or end is None:
                out[str(channel)] = (f"{interface}:{name}: no drop counter (python-can exposes none; "
                                     f"counter and rate checks apply)")
            else:
                out[str(channel)] = {k: end[k] - start[k] for k in start if k in end}
        return out

    def _kernel_dropped(self) -> bool:
        return any(isinstance(v, dict) and any(n > 0 for n in v.values()) for v in self._kernel_drops().values())


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "record", help="log the config's buses to .blf/.asc/candump .log/.trc/.mf4, counting any dropped frame",
        description="Log the planner and vehicle buses of the config (vehicle = channel 0, planner = "
                    "channel 1) until --duration, --max-frames or Ctrl-C/SIGTERM; print a summary "
                    "with counter gaps and rate gaps. Exits 1 (and is not lossless) when no frame was seen.")
    parser.add_argument("-c", "--config", required=True, help="gateway YAML config (buses, dbc, roles)")
    parser.add_argument("-o", "--output", required=True,
                        help=f"log file; python-can format by suffix ({', '.join(RECORD_SUFFIXES)}; .csv only "
                             f"for a shared bus: it stores no channel)")
    parser.add_argument("--overwrite", action="store_true", help="replace an existing output (default: refuse)")
    parser.add_argument("--duration", type=float, help="seconds to record (default: until interrupted)")
    parser.add_argument("--max-frames", type=int, help="stop after this many frames (default: no limit)")
    parser.add_argument("--summary", help="also write the summary JSON to this file (default: stdout only)")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from ..config import load_config
    from ..wiring import open_buses

    if args.duration is not None and args.duration <= 0:
        raise UserError(f"--duration must be > 0 s, got {args.duration}")
    if args.max_frames is not None and args.max_frames <= 0:
        raise UserError(f"--max-frames must be > 0, got {args.max_frames}")
    output = Path(args.output)
    suffix = log_suffix(output)
    if suffix not in RECORD_SUFFIXES:
        raise UserError(f"-o {output}: unknown log format (use one of {', '.join(RECORD_SUFFIXES)})")
    if not output.parent.exists():
        raise UserError(f"-o {output}: directory {output.parent} does not exist")
    if output.exists() and not args.overwrite:
        raise UserError(f"-o {output}: file exists (give --overwrite to replace it)")
    config = load_config(args.config, validate_model=False)
    if suffix in CHANNELLESS and not config.shared_bus:
        raise UserError(f"-o {output}: python-can's {suffix} stores no channel, the planner and vehicle buses "
                        f"would merge (use .blf, .asc, .log, .trc or .mf4)")
    planner_bus, vehicle_bus = open_buses(config)
    if planner_bus is vehicle_bus:
        buses = {0: vehicle_bus}
        interfaces = {0: (config.vehicle_bus.interface, config.vehicle_bus.channel)}
        command_channel = 0
    else:
        vehicle, planner = DEFAULT_LOG_CHANNELS["vehicle"], DEFAULT_LOG_CHANNELS["planner"]
        buses = {vehicle: vehicle_bus, planner: planner_bus}
        interfaces = {vehicle: (config.vehicle_bus.interface, config.vehicle_bus.channel),
                      planner: (config.planner_bus.interface, config.planner_bus.channel)}
        command_channel = planner
    command_message = config.roles["command_in"].message if "command_in" in config.roles else None
    recorder = None
    previous = signal.getsignal(signal.SIGTERM)
    try:
        recorder = BusRecorder(buses, args.output, config.database, command_channel, command_message,
                               args.max_frames, interfaces=interfaces)
        signal.signal(signal.SIGTERM, lambda *_: recorder.done.set())
        with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C ends the recording, not the summary
            recorder.wait(args.duration)
    finally:
        signal.signal(signal.SIGTERM, previous)
        if recorder is not None:
            recorder.stop()
        for bus in {id(b): b for b in (planner_bus, vehicle_bus)}.values():
            bus.shutdown()
    names = {m.frame_id: m.name for m in config.database.messages}
    summary = recorder.summary(names)
    text = json.dumps(summary, indent=1)
    if args.summary:
        Path(args.summary).write_text(text)
    print(text)
    if summary["frames"] == 0:
        where = ", ".join(f"{i}:{c}" for i, c in interfaces.values())
        print(f"dbw-gateway record: warning: no frame seen in {summary['duration_s']} s on {where} "
              f"(is anything sending? are the config's buses right?)", file=sys.stderr)
        return NO_FRAME_EXIT
    return 0
