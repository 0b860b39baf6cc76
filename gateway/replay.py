"""`dbw-gateway replay`: a recorded drive through the gateway, beside what the car's gateway sent.

    dbw-gateway replay drive.blf -c config/gateway.yaml -o replay.csv --telemetry replay.jsonl
    dbw-gateway replay drive.blf -c config/vehicle.yaml --realtime -o replay.csv   # like canplayer

A log (any python-can format, `dbw_gateway.learn.logfile`) holds the planner's commands and the car's
reports (the inputs) and the command the car's gateway sent (the output, the command_out frame on the
vehicle channel). Replay feeds the inputs to a gateway built from CONFIG and writes, per planner
command, what the gateway would send (`u_replay`) beside what was sent (`u_sent`), with the planner's
command (`u2`) and the replayed cycle's mode and reason.

* Lockstep (default): the real `GatewayLoop` (dbw_gateway.loop.build_gateway, the same wiring as the
  daemon) on private python-can virtual buses, polled after every frame, its clock the log's time
  stamps: as fast as the CPU allows and the same result every time. Its telemetry records are
  written as JSON Lines (`--telemetry`), with the envelope the Zenoh publisher adds. The state
  file is not read or written (a replay must not change what the car learnt).
* `--realtime`: the inputs are played onto the config's buses at the log's pace (python-can's
  `MessageSync`, as `can.player` does), with `dbw-gateway run` (or a car's gateway) between them;
  the command frames that come back on the vehicle bus are what it would send.

Which frames are inputs: every frame on the planner channel whose ID the vehicle channel does not
carry earlier (a report the car's gateway forwarded is the vehicle's, not the planner's), and every
vehicle-channel frame except the command_out frame and IDs the planner channel carried first.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from .errors import UserError

# realtime: how long after the last played frame the gateway's last outputs are still waited for
REALTIME_DRAIN_S = 0.2
NOTHING_BACK_EXIT = 1      # the replay ran but the gateway sent nothing: a failure for scripts
COMPARE_COLUMNS = ("t", "u2", "u_sent", "u_replay", "difference", "mode", "reason")


@dataclass
class ReplayInputs:
    """A log split into what is fed to the gateway and what the car's gateway sent."""

    fed: list[tuple[bool, can.Message]]   # (to the planner side?, frame) in the log's order
    sent: list[can.Message]               # the car's gateway's command frames
    shared: bool

    def inputs_in_time_order(self) -> list[tuple[bool, can.Message]]:
        """(from_planner, frame) by time stamp; at equal stamps in the log's order (a stable sort)."""
        return sorted(self.fed, key=lambda item: item[1].timestamp)


@dataclass
class CycleRow:
    t: float
    u2: float
    u_sent: float = math.nan
    u_replay: float = math.nan
    mode: str = ""
    reason: str = ""

    def as_list(self) -> list[Any]:
        difference = self.u_replay - self.u_sent
        return [f"{self.t:.6f}", *(_num(v) for v in (self.u2, self.u_sent, self.u_replay, difference)),
                self.mode, self.reason]


def _num(value: float) -> str:
    return "" if not math.isfinite(value) else f"{value:.9g}"


@dataclass
class ReplayResult:
    rows: list[CycleRow]
    inputs: int
    outputs: int
    telemetry_records: int
    counters: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        both = [r for r in self.rows if math.isfinite(r.u_sent) and math.isfinite(r.u_replay)]
        diffs = [abs(r.u_replay - r.u_sent) for r in both]
        return {"commands": len(self.rows), "inputs_fed": self.inputs, "outputs": self.outputs,
                "compared": len(both),
                "missing_replay": sum(1 for r in self.rows if not math.isfinite(r.u_replay)),
                "missing_sent": sum(1 for r in self.rows if not math.isfinite(r.u_sent)),
                "max_abs_difference_rad": round(max(diffs), 9) if diffs else None,
                "telemetry_records": self.telemetry_records}


def split_log(frames: Iterable[can.Message], channels: Iterable[Any], channel_map: dict[str, Any],
              command_in: tuple[int, bool], command_out: tuple[int, bool], shared: bool) -> ReplayInputs:
    """Sort a log's frames into planner inputs, vehicle inputs and the commands the car's gateway sent."""
    planner_ch, vehicle_ch = channel_map["planner"], channel_map["vehicle"]
    tagged = [(c, m) for m, c in zip(frames, channels, strict=True)]
    first: dict[tuple[Any, int], float] = {}
    for channel, msg in tagged:
        key = (channel, msg.arbitration_id)
        first.setdefault(key, msg.timestamp)
    inputs = ReplayInputs([], [], shared)
    for channel, msg in tagged:
        key = (msg.arbitration_id, bool(msg.is_extended_id))
        if shared:
            if channel != planner_ch:
                continue
            if key == command_out:
                inputs.sent.append(msg)
            else:
                inputs.fed.append((True, msg))
            continue
        if channel == vehicle_ch and key == command_out:
            inputs.sent.append(msg)
        elif channel == planner_ch:
            elsewhere = first.get((vehicle_ch, msg.arbitration_id), math.inf)
            if key == command_in or elsewhere >= first[(planner_ch, msg.arbitration_id)]:
                inputs.fed.append((True, msg))
        elif channel == vehicle_ch:
            elsewhere = first.get((planner_ch, msg.arbitration_id), math.inf)
            if elsewhere >= first[(vehicle_ch, msg.arbitration_id)]:
                inputs.fed.append((False, msg))
    if not any(to_planner and _is(m, command_in) for to_planner, m in inputs.fed):
        raise UserError("the log holds no planner command (command_in) on the planner channel: nothing to replay")
    return inputs


def _is(msg: can.Message, key: tuple[int, bool]) -> bool:
    return (msg.arbitration_id, bool(msg.is_extended_id)) == key


class JsonLinesTelemetry:
    """The gateway's telemetry sink for a replay: each cycle record as one JSON line, with the
    envelope (v, seq, session) the Zenoh publisher adds, so `telemetry` tools read it alike."""

    def __init__(self, path: Path | None) -> None:
        from .telemetry import schema

        self._schema = schema
        self._handle = path.open("w") if path is not None else None
        self.session = uuid.uuid4().hex[:16]
        self.records: list[dict[str, Any]] = []

    def publish_cycle(self, record: dict) -> None:
        out = {"v": self._schema.SCHEMA_VERSION, "seq": len(self.records), "session": self.session, **record}
        self.records.append(out)
        if self._handle is not None:
            self._handle.write(self._schema.encode(out).decode() + "\n")

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None


class _Decoder:
    """The command signal of the planner's and the gateway's command frames, in rad (SI)."""

    def __init__(self, config) -> None:
        from .units import si_factor

        self.roles = {}
        for role in ("command_in", "command_out"):
            rs = config.roles[role]
            message = config.database.get_message_by_name(rs.message)
            signal = message.get_signal_by_name(rs.signal)
            self.roles[role] = (message, rs.signal, si_factor(signal.unit, f"{rs.message}.{rs.signal}"))

    def key(self, role: str) -> tuple[int, bool]:
        message = self.roles[role][0]
        return message.frame_id, bool(message.is_extended_frame)

    def value(self, role: str, msg: can.Message) -> float:
        message, signal, factor = self.roles[role]
        try:
            return float(message.decode(bytes(msg.data), decode_choices=False)[signal]) * factor
        except Exception:  # a malformed frame in the log: no value, the row keeps NaN
            return math.nan


def _pair(rows: list[CycleRow], times: list[float], values: list[float], attr: str) -> None:
    """Give each command row the first output at or after its time and before the next command's."""
    j = 0
    for i, row in enumerate(rows):
        end = rows[i + 1].t if i + 1 < len(rows) else math.inf
        while j < len(times) and times[j] < row.t:
            j += 1
        if j < len(times) and times[j] < end:
            setattr(row, attr, values[j])
            j += 1


def replay_lockstep(inputs: ReplayInputs, config, telemetry: JsonLinesTelemetry) -> ReplayResult:
    """Feed the inputs to the real gateway loop on private virtual buses, clocked by the log."""
    from .loop import build_gateway

    decoder = _Decoder(config)
    tag = f"replay-{uuid.uuid4().hex[:10]}"
    planner_name, vehicle_name = f"{tag}-planner", f"{tag}-vehicle"
    if inputs.shared:
        vehicle_name = planner_name
    feed_planner = can.Bus(interface="virtual", channel=planner_name)
    feed_vehicle = feed_planner if inputs.shared else can.Bus(interface="virtual", channel=vehicle_name)
    gw_planner = can.Bus(interface="virtual", channel=planner_name)
    gw_vehicle = gw_planner if inputs.shared else can.Bus(interface="virtual", channel=vehicle_name)
    now = [0.0]
    gateway = build_gateway(config, planner_bus=gw_planner, vehicle_bus=gw_vehicle, clock=lambda: now[0],
                            telemetry=telemetry)
    out_key = decoder.key("command_out")
    rows: list[CycleRow] = []
    replay_times: list[float] = []
    replay_values: list[float] = []
    fed = outputs = 0
    try:
        for from_planner, msg in inputs.inputs_in_time_order():
            now[0] = msg.timestamp
            (feed_planner if from_planner else feed_vehicle).send(msg)
            fed += 1
            if from_planner and _is(msg, decoder.key("command_in")):
                rows.append(CycleRow(t=msg.timestamp, u2=decoder.value("command_in", msg)))
            gateway.poll(0.0)
            for bus in {id(b): b for b in (feed_vehicle, feed_planner)}.values():
                out = bus.recv(0.0)
                while out is not None:
                    if _is(out, out_key) and (bus is feed_vehicle):
                        outputs += 1
                        replay_times.append(now[0])
                        replay_values.append(decoder.value("command_out", out))
                    out = bus.recv(0.0)
        counters = dict(gateway.counters)
    finally:
        gateway.close()
        for bus in {id(b): b for b in (feed_planner, feed_vehicle, gw_planner, gw_vehicle)}.values():
            bus.shutdown()
    _pair(rows, replay_times, replay_values, "u_replay")
    _pair(rows, [m.timestamp for m in inputs.sent], [decoder.value("command_out", m) for m in inputs.sent],
          "u_sent")
    _modes(rows, telemetry.records)
    return ReplayResult(rows, fed, outputs, len(telemetry.records), counters)


def _modes(rows: list[CycleRow], records: list[dict[str, Any]]) -> None:
    """Mode and reason of each replayed cycle (telemetry records carry the command's time `t`)."""
    by_time = {round(float(r["t"]), 6): r for r in records if r.get("t") is not None}
    for row in rows:
        record = by_time.get(round(row.t, 6))
        if record is not None:
            row.mode = str(record.get("mode") or "")
            row.reason = str(record.get("reason") or "")


def replay_realtime(inputs: ReplayInputs, config, planner_bus: can.BusABC, vehicle_bus: can.BusABC,
                    stop: threading.Event | None = None, sleep: Callable[[float], None] = time.sleep) -> ReplayResult:
    """Play the inputs onto the buses at the log's pace; collect the command frames the gateway sends."""
    decoder = _Decoder(config)
    out_key = decoder.key("command_out")
    stop = stop or threading.Event()
    order = inputs.inputs_in_time_order()
    t0_log = order[0][1].timestamp
    received: list[tuple[float, float]] = []      # (log time, value) of every gateway command seen
    done = threading.Event()
    start_wall = [0.0]

    def listen() -> None:
        while not done.is_set():
            msg = vehicle_bus.recv(0.02)
            if msg is not None and _is(msg, out_key):
                received.append((t0_log + time.time() - start_wall[0], decoder.value("command_out", msg)))

    listener = None if inputs.shared else threading.Thread(target=listen, name="replay-listen", daemon=True)
    rows: list[CycleRow] = []
    fed = 0
    start_wall[0] = time.time()
    if listener is not None:
        listener.start()
    try:
        for from_planner, msg in order:
            if stop.is_set():
                break
            wait = start_wall[0] + (msg.timestamp - t0_log) - time.time()
            if wait > 0:
                sleep(wait)
            frame = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                                data=msg.data, dlc=msg.dlc, is_fd=msg.is_fd)
            (planner_bus if from_planner else vehicle_bus).send(frame)
            fed += 1
            if from_planner and _is(msg, decoder.key("command_in")):
                rows.append(CycleRow(t=msg.timestamp, u2=decoder.value("command_in", msg)))
            if inputs.shared:
                reply = planner_bus.recv(0.0)
                while reply is not None:
                    if _is(reply, out_key):
                        received.append((t0_log + time.time() - start_wall[0], decoder.value("command_out", reply)))
                    reply = planner_bus.recv(0.0)
        sleep(REALTIME_DRAIN_S)
    finally:
        done.set()
        if listener is not None:
            listener.join(timeout=1.0)
    _pair(rows, [t for t, _ in received], [v for _, v in received], "u_replay")
    _pair(rows, [m.timestamp for m in inputs.sent], [decoder.value("command_out", m) for m in inputs.sent],
          "u_sent")
    return ReplayResult(rows, fed, len(received), 0)


def write_compare_csv(rows: list[CycleRow], path: Path) -> None:
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(COMPARE_COLUMNS)
        writer.writerows(row.as_list() for row in rows)


# ------------------------------------------------------------------------------------------- CLI


def add_parser(subparsers) -> argparse.ArgumentParser:
    from .learn.dataset import log_channel

    parser = subparsers.add_parser(
        "replay", help="run a recorded drive through the gateway, beside what was sent",
        description="Feed a CAN log's planner commands and vehicle reports to the gateway of CONFIG and write, "
                    "per command, what it would send beside what the log's gateway sent (CSV), and its "
                    "telemetry records (JSON Lines). Lockstep by default (the log's clock, deterministic); "
                    "--realtime plays the log onto the config's buses like canplayer, for `dbw-gateway run`.")
    parser.add_argument("log", type=Path, help="CAN log (.blf, .asc, candump .log, .trc, .csv, .mf4)")
    parser.add_argument("-c", "--config", type=Path, required=True, help="gateway YAML config (model, gains, buses)")
    parser.add_argument("-o", "--output", type=Path, required=True,
                        help=f"comparison CSV, one row per planner command: {', '.join(COMPARE_COLUMNS)}")
    parser.add_argument("--telemetry", type=Path, default=None,
                        help="(lockstep) the replayed gateway's cycle records as JSON Lines (default: none)")
    parser.add_argument("--realtime", action="store_true",
                        help="play the log onto the config's buses at its own pace (default: lockstep)")
    parser.add_argument("--planner-channel", type=log_channel, default=None, metavar="N|NAME",
                        help="log channel of the planner bus (default: named 'planner', else 1)")
    parser.add_argument("--vehicle-channel", type=log_channel, default=None, metavar="N|NAME",
                        help="log channel of the vehicle bus (default: named 'vehicle', else 0)")
    parser.add_argument("--overwrite", action="store_true", help="replace existing outputs (default: refuse)")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    from .config import StateConfig, load_config
    from .learn.canlog import resolve_channels
    from .learn.logfile import read_log_frames, sorted_channels
    from .outputs import check_output

    if args.realtime and args.telemetry is not None:
        raise UserError("--telemetry is lockstep's (in --realtime the gateway under test publishes its own)")
    check_output(args.output, args.overwrite, "-o")
    check_output(args.telemetry, args.overwrite, "--telemetry")
    config = load_config(args.config)
    config = dataclasses.replace(config, state=StateConfig(None))    # the car's learnt state stays as it is
    read = read_log_frames(args.log)
    channel_map = resolve_channels({"planner": args.planner_channel, "vehicle": args.vehicle_channel},
                                   sorted_channels(read.channels), config.shared_bus)
    decoder = _Decoder(config)
    single = len(set(read.channels)) == 1
    if single and not config.shared_bus and decoder.key("command_in") == decoder.key("command_out"):
        raise UserError(f"{args.log}: one channel, and command_in and command_out are the same frame "
                        f"({config.roles['command_in'].message}): the planner's commands and the gateway's "
                        f"cannot be told apart")
    inputs = split_log(read.frames, read.channels, channel_map, decoder.key("command_in"),
                       decoder.key("command_out"), shared=single or config.shared_bus)
    if args.realtime:
        result = _run_realtime(inputs, config)
    else:
        telemetry = JsonLinesTelemetry(args.telemetry)
        try:
            result = replay_lockstep(inputs, config, telemetry)
        finally:
            telemetry.close()
    write_compare_csv(result.rows, args.output)
    print(json.dumps({"output": str(args.output), "mode": "realtime" if args.realtime else "lockstep",
                      **result.summary()}, sort_keys=True))
    if result.outputs == 0:
        print("dbw-gateway replay: warning: no command came back on the vehicle bus"
              + (" (is `dbw-gateway run` between the config's buses?)" if args.realtime else ""), file=sys.stderr)
        return NOTHING_BACK_EXIT
    return 0


def _run_realtime(inputs: ReplayInputs, config) -> ReplayResult:
    from .wiring import buses_until_sigterm

    with buses_until_sigterm(config) as (planner_bus, vehicle_bus, stop):
        return replay_realtime(inputs, config, planner_bus, vehicle_bus, stop=stop)
