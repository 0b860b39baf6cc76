"""Reading CAN log files (python-can formats) into decoded, SI-unit role time series.

A log is read with python-can's `LogReader` (`dbw_gateway.learn.logfile`: format by suffix, channels by
number or interface name, a cut log refused); every frame of a role's message on that role's bus channel is decoded with cantools and scaled to SI
with `dbw_gateway.units`. An unreadable, empty or truncated-to-nothing log is a `UserError`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import can
import numpy as np

from ..codec import fit_payload, used_length
from ..errors import UserError
from ..units import si_factor
from .carconfig import BUS_NAMES, DEFAULT_LOG_CHANNELS, LearnConfig
from .logfile import LOG_SUFFIXES, ChannelKey, read_log_frames, sorted_channels

__all__ = ["LOG_SUFFIXES", "DecodedLog", "RoleSeries", "decode_log", "read_frames", "resolve_channels"]

# Roles sent by the planner (logged on the planner channel); every other role comes from the vehicle bus.
PLANNER_ROLES = ("command_in",)


@dataclass
class RoleSeries:
    """One role's samples in time order: receipt time (s, log clock) and value (SI)."""

    role: str
    t: np.ndarray
    value: np.ndarray


@dataclass
class DecodedLog:
    path: Path
    series: dict[str, RoleSeries]
    frames_total: int
    frames_used: int
    decode_errors: int
    channels_seen: list[ChannelKey]
    notes: list[str] = field(default_factory=list)


def read_frames(path: str | Path) -> list[can.Message]:
    """All data frames of a log file (see `logfile.read_log_frames` for what is refused)."""
    return read_log_frames(path).frames


def resolve_channels(requested: Mapping[str, ChannelKey | None] | None, seen: list[ChannelKey],
                     shared_bus: bool = False) -> dict[str, ChannelKey]:
    """Bus name → log channel: the one asked for (number or name), else by name, else 0/1.

    An unset bus is the channel of its own name when the log has one (candump with interfaces named
    `planner` and `vehicle`), else `DEFAULT_LOG_CHANNELS`. A log with a single channel carries every
    bus. A channel asked for (or defaulted to) that the log does not hold is a `UserError` listing
    the channels present, never a silent merge.
    """
    asked = dict(requested or {})
    if len(seen) == 1:
        return {bus: seen[0] for bus in BUS_NAMES}
    names = {c.lower(): c for c in seen if isinstance(c, str)}
    out: dict[str, ChannelKey] = {}
    for bus in BUS_NAMES:
        value = asked.get(bus)
        if isinstance(value, str):
            value = names.get(value.lower(), value)
        if value is None:
            value = names.get(bus, DEFAULT_LOG_CHANNELS[bus])
        out[bus] = value
    if shared_bus:
        return out
    absent = [bus for bus in BUS_NAMES if out[bus] not in seen]
    if absent:
        present = ", ".join(map(str, seen))
        detail = "; ".join(f"the {bus} bus as channel {out[bus]!r}" for bus in absent)
        raise UserError(f"the log has no frames on {detail} (channels present: {present}); give "
                        f"--planner-channel/--vehicle-channel as a number or an interface name")
    return out


def decode_log(path: str | Path, config: LearnConfig, roles: list[str] | None = None,
               channels: Mapping[str, ChannelKey | None] | None = None, optional: list[str] | tuple[str, ...] = (),
               accept_truncated: bool = False) -> DecodedLog:
    """Decode the given roles (default: every role in the config) from one log file.

    A role in `optional` that the log does not carry is left out (and named in `notes`) instead of
    refusing the log. A frame shorter than its DBC length is decoded when it still holds every signal
    of its message, a longer one has its extra bytes ignored (the kit's drivers: `dlc >= sizeof`).

    `channels` maps bus name → log channel, a number or an interface name (unset: see
    `resolve_channels`). When the log holds a single channel, every role is taken from it (a car
    logged on one bus). `accept_truncated` keeps the frames of a log cut short (named in `notes`).
    """
    path = Path(path)
    db = config.load_dbc()
    wanted = list(config.roles) if roles is None else list(roles)
    unknown = [r for r in wanted if r not in config.roles]
    if unknown:
        raise UserError(f"{config.path}: role(s) {', '.join(unknown)} not mapped under 'roles'")
    read = read_log_frames(path, accept_truncated=accept_truncated)
    frames = read.frames
    seen = sorted_channels(read.channels)
    notes: list[str] = [] if read.problem is None else [f"log cut short, its {len(frames)} frames used: {read.problem}"]
    single = len(seen) == 1 or config.shared_bus
    channel_map = resolve_channels(channels, seen, config.shared_bus)
    if single and "command_out" in wanted and "command_in" in wanted:
        cin, cout = config.roles["command_in"], config.roles["command_out"]
        if cin.message == cout.message:
            notes.append("command_in and command_out are the same frame on one channel: command_out "
                         "is not separable and was left out")
            wanted = [r for r in wanted if r != "command_out"]
    # (arbitration id, channel) -> list of (role, signal name, SI factor)
    routes: dict[tuple[int, ChannelKey], list[tuple[str, str, float]]] = {}
    messages = {}
    needed: dict[int, int] = {}
    for role in wanted:
        rs = config.roles[role]
        message = db.get_message_by_name(rs.message)
        signal = message.get_signal_by_name(rs.signal)
        factor = si_factor(signal.unit, f"{config.dbc_path.name}: {rs.message}.{rs.signal}")
        bus = "planner" if role in PLANNER_ROLES else "vehicle"
        key = (message.frame_id, channel_map[bus])
        routes.setdefault(key, []).append((role, rs.signal, factor))
        messages[message.frame_id] = message
        needed[message.frame_id] = used_length(message)
    times: dict[str, list[float]] = {r: [] for r in wanted}
    values: dict[str, list[float]] = {r: [] for r in wanted}
    used = errors = 0
    short: dict[int, int] = {}       # frame id -> length of a frame too short for its signals
    for frame, channel in zip(frames, read.channels, strict=True):
        route = routes.get((frame.arbitration_id, channel))
        if route is None:
            continue
        message = messages[frame.arbitration_id]
        payload = fit_payload(bytes(frame.data), message.length, needed[frame.arbitration_id])
        if payload is None:      # a signal's bytes are missing: counted, reported, not used
            errors += 1
            short[frame.arbitration_id] = len(frame.data)
            continue
        try:
            decoded = cast("dict[str, float]", message.decode(payload, decode_choices=False))
        except Exception:  # malformed payload: counted, reported, not used
            errors += 1
            continue
        used += 1
        for role, signal_name, factor in route:
            times[role].append(float(frame.timestamp))
            values[role].append(float(decoded[signal_name]) * factor)
    absent_optional = [r for r in wanted if not times[r] and r in optional]
    if absent_optional:
        notes.append(f"role(s) not in this log, left out: {', '.join(absent_optional)}")
        wanted = [r for r in wanted if r not in absent_optional]
    missing = [r for r in wanted if not times[r]]
    if missing:
        def detail(role: str) -> str:
            message = db.get_message_by_name(config.roles[role].message)
            text = (f"{role} ({message.name}.{config.roles[role].signal}, channel "
                    f"{channel_map['planner' if role in PLANNER_ROLES else 'vehicle']}")
            if message.frame_id in short:
                text += (f": its frames have {short[message.frame_id]} bytes, its signals use "
                         f"{needed[message.frame_id]}")
            return text + ")"

        details = ", ".join(detail(r) for r in missing)
        raise UserError(f"{path}: signal(s) missing from the log: {details}; channels present: "
                        f"{', '.join(map(str, seen))}")
    series = {}
    for role in wanted:
        t = np.asarray(times[role])
        v = np.asarray(values[role])
        order = np.argsort(t, kind="stable")
        series[role] = RoleSeries(role, t[order], v[order])
    return DecodedLog(path=path, series=series, frames_total=len(frames), frames_used=used,
                      decode_errors=errors, channels_seen=seen, notes=notes)
