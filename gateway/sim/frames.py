"""The simulator's side of the DBC: cantools encode/decode of the frames the planner and the car exchange.

The car speaks the Dataspeed-style DBC (SteeringReport, WheelSpeedReport, AccelReport, GyroReport by
name); which message carries the planner's command (command_in) and which one the ECU obeys
(command_out) comes from the config's role table, so a split bus and a shared bus both work. Values go
in and come out in SI; the DBC's units are converted with `dbw_gateway.units`, and values are clipped to
the signal's range first (a real ECU saturates, it does not wrap).
"""

from __future__ import annotations

from copy import deepcopy
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import can
import cantools
from cantools.database.utils import create_encode_decode_formats, decode_data, encode_data

from ..errors import UserError
from ..units import si_factor

REPORT_MESSAGES = ("SteeringReport", "WheelSpeedReport", "AccelReport", "GyroReport")
PLANNER_STATUS = "PlannerStatus"   # planner → gateway: its own lateral error (optional role)


class SimFrame(can.Message):
    """A simulator frame: a can.Message that is built and deep-copied without `Message.__init__`.

    python-can's virtual bus deep-copies every frame for each receiver. `Message.__deepcopy__` copies
    the payload with `copy.deepcopy(bytearray)`, which takes copy's generic reduce path, and every
    copy goes through `Message.__init__` and its twelve keyword arguments: together about three
    quarters of a send (docs/performance.md). A SimFrame fills its slots directly: the same fields,
    its own payload, an immutable channel shared rather than deep-copied (any other is deep-copied
    as python-can does), and a SimFrame again, so the gateway's forwarded copies stay cheap too.
    The gateway builds plain can.Message; the lockstep bus sends those as SimFrames (`copy_of`).
    """

    __slots__ = ()

    @classmethod
    def data_frame(cls, arbitration_id: int, is_extended_id: bool, data: bytes, timestamp: float) -> SimFrame:
        """A data frame with `data` as its payload (copied into its own bytearray), received side,
        no channel: what `SimFrame(timestamp=..., arbitration_id=..., is_extended_id=..., data=...)`
        gives, without the keyword call."""
        frame = _new(cls)
        frame.timestamp = timestamp
        frame.arbitration_id = arbitration_id
        frame.is_extended_id = is_extended_id
        frame.is_remote_frame = False
        frame.is_error_frame = False
        frame.channel = None
        frame.data = payload = bytearray(data)
        frame.dlc = len(payload)
        frame.is_fd = False
        frame.is_rx = True
        frame.bitrate_switch = False
        frame.error_state_indicator = False
        return frame

    @classmethod
    def copy_of(cls, msg: can.Message, memo: dict[int, Any] | None = None) -> SimFrame:
        """A SimFrame with `msg`'s fields and its own payload (what deep-copying a SimFrame gives)."""
        copy = _new(cls)
        copy.timestamp = msg.timestamp
        copy.arbitration_id = msg.arbitration_id
        copy.is_extended_id = msg.is_extended_id
        copy.is_remote_frame = msg.is_remote_frame
        copy.is_error_frame = msg.is_error_frame
        channel = msg.channel
        copy.channel = channel if channel is None or type(channel) in _IMMUTABLE_CHANNELS else deepcopy(channel, memo)
        copy.dlc = msg.dlc
        copy.data = bytearray(msg.data)
        copy.is_fd = msg.is_fd
        copy.is_rx = msg.is_rx
        copy.bitrate_switch = msg.bitrate_switch
        copy.error_state_indicator = msg.error_state_indicator
        return copy

    def __deepcopy__(self, memo: dict[int, Any] | None) -> SimFrame:
        return SimFrame.copy_of(self, memo)


_new = object.__new__
_IMMUTABLE_CHANNELS = (str, int)     # what deepcopy returns as is


@dataclass(frozen=True)
class _SignalSpec:
    name: str
    to_dbc: float       # SI value × to_dbc = DBC physical value
    lo: float
    hi: float


class _MessageCodec:
    """Encode SI values of one message; signals not given are sent as 0."""

    def __init__(self, message, where: str) -> None:
        self.message = message
        self.frame_id = message.frame_id
        self.is_extended = message.is_extended_frame
        self.specs = {}
        for sig in message.signals:
            factor = si_factor(sig.unit, f"{where}: {message.name}.{sig.name}")
            lo = sig.minimum if sig.minimum is not None else -float("inf")
            hi = sig.maximum if sig.maximum is not None else float("inf")
            self.specs[sig.name] = _SignalSpec(sig.name, 1.0 / factor, lo, hi)
        self._zero = {name: 0 for name in self.specs}
        # A plain message is encoded by cantools' encode_data with its formats built once (what
        # Message.encode does after its wrapper calls); a multiplexed one by Message.encode.
        self._length = message.length
        self._direct = not (message.is_multiplexed() or message.is_container)
        self._signals = list(message.signals)
        self._formats = create_encode_decode_formats(self._signals, self._length)
        # Signals of one byte order (every message of the project's DBC): what encode_data does with
        # numbers, each signal's own numeric_scaled_to_raw and the bit format of that byte order,
        # without its per-call type checks and the pack of the other, empty, format. Equal to it to
        # the byte (tests/test_sim_frames.py).
        orders = {sig.byte_order for sig in self._signals}
        self._pack = None
        if self._direct and len(orders) == 1:
            little = orders == {"little_endian"}
            self._pack = (self._formats.little_endian if little else self._formats.big_endian).pack
            self._order: Literal["little", "big"] = "little" if little else "big"
            self._to_raw = {sig.name: sig.conversion.numeric_scaled_to_raw for sig in self._signals}
            self._raw_zero = {name: to_raw(0) for name, to_raw in self._to_raw.items()}

    def encode(self, values_si: dict[str, float]) -> bytes:
        specs = self.specs
        if self._pack is not None:
            raw = dict(self._raw_zero)
            to_raw = self._to_raw
            for name, value in values_si.items():
                spec = specs[name]
                v = value * spec.to_dbc
                raw[name] = to_raw[name](spec.lo if v < spec.lo else (spec.hi if v > spec.hi else v))
            return int.from_bytes(self._pack(raw), self._order).to_bytes(self._length, "big")
        data = dict(self._zero)
        for name, value in values_si.items():
            spec = specs[name]
            v = value * spec.to_dbc
            data[name] = spec.lo if v < spec.lo else (spec.hi if v > spec.hi else v)
        if self._direct:
            return self._encode_data(data)
        return self.message.encode(data, strict=False)

    def _encode_data(self, data: dict[str, float]) -> bytes:
        """cantools' encode_data with the formats built once (what Message.encode does after its wrapper
        calls): messages of mixed byte orders, and the reference of the one-order path."""
        return encode_data(data, self._signals, self._formats, True).to_bytes(self._length, "big")

    def decode(self, payload: bytes) -> dict[str, float]:
        raw: dict[str, float]
        if self._direct:   # (data, length, signals, formats, decode_choices, scaling, truncated, excess)
            raw = decode_data(payload, self._length, self._signals, self._formats,  # type: ignore[assignment]
                              False, True, False, True)
        else:
            raw = self.message.decode(payload, decode_choices=False)
        specs = self.specs
        return {name: value / specs[name].to_dbc for name, value in raw.items()}

    def frame(self, values_si: dict[str, float], timestamp: float) -> can.Message:
        return SimFrame.data_frame(self.frame_id, self.is_extended, self.encode(values_si), timestamp)


class SimCodec:
    """All frames of the simulated car and planner, from one DBC and the command roles."""

    def __init__(self, dbc_path: str | Path, command_in: tuple[str, str] = ("SteeringCmd", "SCMD"),
                 command_out: tuple[str, str] = ("SteeringCmd", "SCMD")) -> None:
        where = str(dbc_path)
        try:
            db = cantools.database.load_file(str(dbc_path))
        except FileNotFoundError:
            raise UserError(f"{where}: DBC file not found") from None
        except Exception as exc:  # cantools raises its own parse errors
            raise UserError(f"{where}: not a readable DBC ({str(exc).splitlines()[0]})") from None
        if not isinstance(db, cantools.database.can.Database):
            raise UserError(f"{where}: not a CAN database")
        self.db = db
        self.command_in = self._codec(command_in[0], where)
        self.command_in_signal = self._signal(self.command_in, command_in, where)
        self.command_out = self._codec(command_out[0], where)
        self.command_out_signal = self._signal(self.command_out, command_out, where)
        self.reports = {name: self._codec(name, where) for name in REPORT_MESSAGES}
        # optional (contract B): the planner's own lateral error; None when the DBC lacks it
        try:
            status = self.db.get_message_by_name(PLANNER_STATUS)
        except KeyError:
            status = None
        self.planner_status = _MessageCodec(status, where) if status is not None else None

    def _codec(self, name: str, where: str) -> _MessageCodec:
        try:
            return _MessageCodec(self.db.get_message_by_name(name), where)
        except KeyError:
            raise UserError(f"{where}: the simulator needs message {name!r}, which the DBC lacks") from None

    @staticmethod
    def _signal(codec: _MessageCodec, role: tuple[str, str], where: str) -> str:
        if role[1] not in codec.specs:
            raise UserError(f"{where}: message {role[0]} has no signal {role[1]!r}")
        return role[1]
