"""Role codec: CAN frames ⇄ SI role values, through cantools only.

Why a role layer: the rest of the gateway speaks in roles (``measured_angle``, ``speed``, …) and SI
units, so another vehicle is a different DBC plus a different role map, never different code. All
lookups are resolved once here (message objects, signal names, unit factors, ranges), so the per-frame
work is one cantools call plus a few dict reads.

The compensated command is the planner's own frame with one signal replaced: every other signal
(EN, CLEAR, IGNORE, QUIET, CMD_TYPE, SVEL, COUNT, …) is copied by name, so the ECU sees the planner's
enable bits and rolling counter exactly as sent, even a value past the DBC's declared range. Encoding
u is strict: outside the DBC range of the command signal (or outside what its bits can hold) is a
`FrameError`, never a wrapped value; a copied value that the output frame's bits cannot hold is too.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from functools import partial
from types import MappingProxyType
from typing import Any, Literal, NamedTuple, cast

import cantools
from cantools.database.conversion import (
    IdentityConversion,
    LinearConversion,
    LinearIntegerConversion,
    NamedSignalConversion,
)
from cantools.database.utils import create_encode_decode_formats, decode_data, encode_data

from .errors import UserError
from .roles import COMMAND_ROLES, check_command_copy, require_roles, resolve_role

_NO_ROLES: Mapping[str, float] = MappingProxyType({})


class FrameError(Exception):
    """A frame the gateway cannot use. The loop counts it by `reason`; it is never fatal."""

    def __init__(self, reason: str, frame_id: int, detail: str):
        super().__init__(f"frame 0x{frame_id:03X}: {reason}: {detail}")
        self.reason = reason        # "dlc" | "decode" | "range" | "unknown_id"
        self.frame_id = frame_id
        self.detail = detail


class PlannerCommand(NamedTuple):
    """One decoded planner command frame (a NamedTuple: built once per cycle, cheaply)."""

    u2: float                           # commanded steering-wheel angle, rad
    enabled: bool                       # the planner's enable bit (True when the codec has none)
    signals: Mapping[str, float]        # every signal of the frame, physical DBC units
    roles: Mapping[str, float] = _NO_ROLES  # other roles carried by this frame, SI
    data: bytes = b""                   # the frame's payload as received


@dataclass(frozen=True)
class _Range:
    """Allowed physical range of one output signal (DBC min/max ∩ what the raw bits can hold)."""

    name: str
    low: float
    high: float


def _same_coding(a, b) -> bool:
    """Do two signals put the same physical value into the same bits?"""
    return (a.start == b.start and a.length == b.length and a.byte_order == b.byte_order
            and a.is_signed == b.is_signed and a.is_float == b.is_float and a.scale == b.scale
            and a.offset == b.offset)


def used_length(message) -> int:
    """Bytes a frame of `message` must have to carry every one of its signals (Dataspeed's drivers
    accept any frame at least as long as their struct: `dlc >= sizeof`)."""
    if not message.signals:
        return 0
    unused = create_encode_decode_formats(message.signals, message.length).padding_mask
    used = ~unused & ((1 << (8 * message.length)) - 1)
    lowest = (used & -used).bit_length() - 1       # payload is big-endian: byte 0 is the top byte
    return message.length - lowest // 8


def fit_payload(data: bytes, length: int, needed: int) -> bytes | None:
    """`data` as the DBC's `length` bytes: longer frames cut, shorter ones (still carrying every signal,
    i.e. at least `needed` bytes) zero-padded; None when a signal's bytes are missing."""
    size = len(data)
    if size == length:
        return data
    if size < needed:
        return None
    return data[:length] if size > length else data + bytes(length - size)


def _linear_terms(conversion) -> tuple[int | float | None, int | float] | None:
    """(scale, offset) when cantools' `raw_to_scaled(raw, decode_choices=False)` is exactly
    `raw * scale + offset` ((None, 0) when it is `raw` itself); None for any other conversion.
    An integer conversion's int scale and offset stay ints (an int signal decodes to an int, as in
    cantools; `int | float`, not `float`, so a compiled build does not make them floats)."""
    if type(conversion) is NamedSignalConversion:   # without choices: its inner conversion's result
        conversion = conversion._conversion
    kind = type(conversion)
    if kind is IdentityConversion:
        return None, 0
    if kind is LinearConversion or kind is LinearIntegerConversion:
        return conversion.scale, conversion.offset
    return None


def _unpack_expression(signals: list) -> str | None:
    """cantools' bit unpacking of `signals` (`decode_data`'s first step) as an expression of `data`,
    without the merge with an empty format: None when the signals mix byte orders."""
    orders = {s.byte_order for s in signals}
    if orders == {"little_endian"}:
        return "little(data[::-1])"
    if orders == {"big_endian"}:
        return "big(data)"
    return None


def _compiled_decoder(message, names: Iterable[str], keys: Mapping[str, tuple[str, float | None]] | None = None,
                      ) -> Callable[[bytes], dict[str, float]] | None:
    """A decoder of the signals `names` of `message` for a payload of exactly its length, compiled
    once: cantools' own unpack (its formats), then cantools' own `raw_to_scaled` arithmetic written
    out per signal (`raw * scale + offset`, or `raw` for its identity conversion), so the per-frame
    work is one bitstruct call and one dict display instead of `decode_data`'s loop of method calls.

    `keys` None: {signal: DBC value} in the message's order, as `Message.decode(data,
    decode_choices=False)` gives. Else {key: float(DBC value) × factor} for each signal → (key,
    factor) (the report roles in SI). None when cantools' generic decode must do it (multiplexed,
    container, mixed byte orders, a conversion other than identity or linear). Equal to cantools on
    any payload (tests/test_codec.py)."""
    if message.is_multiplexed() or message.is_container:
        return None
    wanted = set(names)
    signals = [s for s in message.signals if s.name in wanted]   # in the message's order, as cantools builds
    terms = [_linear_terms(s.conversion) for s in signals]
    unpack = _unpack_expression(signals) if signals else None
    if unpack is None or any(t is None for t in terms):
        return None
    constants: dict[str, object] = {}
    values: dict[str, str] = {}
    for k, (signal, term) in enumerate(zip(signals, terms, strict=True)):
        assert term is not None
        scale, offset = term
        values[signal.name] = f"raw[{signal.name!r}]"
        if scale is not None:
            constants[f"s{k}"], constants[f"o{k}"] = scale, offset
            values[signal.name] += f" * s{k} + o{k}"
    items = []
    if keys is None:
        items = [f"{name!r}: {value}" for name, value in values.items()]
    else:
        for k, (name, (key, factor)) in enumerate(keys.items()):    # in the caller's order
            constants[f"f{k}"] = factor
            items.append(f"{key!r}: float({values[name]}) * f{k}")
    formats = create_encode_decode_formats(signals, message.length)
    constants["little"] = formats.little_endian.unpack
    constants["big"] = formats.big_endian.unpack
    source = (f"def make({', '.join(constants)}):\n"
              f"    def decode(data):\n"
              f"        raw = {unpack}\n"
              f"        return {{{', '.join(items)}}}\n"
              f"    return decode\n")
    namespace: dict[str, Any] = {}
    exec(compile(source, f"<decoder {message.name}>", "exec"), namespace)   # noqa: S102 - our own source
    return namespace["make"](**constants)


def _direct_decoder(message, names: Iterable[str]) -> Callable[[bytes], dict[str, float]]:
    """`message.decode(data, decode_choices=False)` restricted to the signals `names`, for a payload of
    exactly the message's length: `_compiled_decoder` where it applies, else cantools' `decode_data`
    with formats built once (what `Message.decode` does for a plain message after three wrapper
    calls); a multiplexed or container message keeps the full `Message.decode` (its layout depends
    on the payload)."""
    names = tuple(names)
    compiled = _compiled_decoder(message, names)
    if compiled is not None:
        return compiled
    if message.is_multiplexed() or message.is_container:
        return partial(message.decode, decode_choices=False)
    wanted = set(names)
    signals = [s for s in message.signals if s.name in wanted]   # in the message's order, as cantools builds
    length = message.length
    formats = create_encode_decode_formats(signals, length)

    def decode(data: bytes) -> dict[str, float]:
        # (data, expected_length, signals, formats, decode_choices, scaling, allow_truncated, allow_excess)
        return decode_data(data, length, signals, formats, False, True, False, True)  # type: ignore[return-value]

    return decode


def _role_decoder(message, entries: tuple[tuple[str, str, float], ...]) -> Callable[[bytes], dict[str, float]] | None:
    """{role: float(DBC value) × SI factor} of a report frame in one step (`_compiled_decoder`), or
    None when the message needs cantools' generic decode. Several roles on one signal: the generic
    path too (one key per signal here)."""
    keys = {signal: (role, factor) for role, signal, factor in entries}
    if len(keys) != len(entries):
        return None
    return _compiled_decoder(message, keys, keys)


def _signal_encoder(signal, length: int) -> Callable[[float], int]:
    """cantools' `encode_data({name: value}, [signal], formats, scaling=True)` for one signal of a
    `length`-byte frame: for a float, the signal's own `numeric_scaled_to_raw` and its own bit format
    (of the other byte order nothing: it packs to 0), without the per-call dict and signal loop;
    any other value type goes through `encode_data` itself. Equal to it (tests/test_codec.py)."""
    signals = [signal]
    formats = create_encode_decode_formats(signals, length)
    name = signal.name
    to_raw = signal.conversion.numeric_scaled_to_raw
    little = signal.byte_order == "little_endian"
    pack = formats.little_endian.pack if little else formats.big_endian.pack
    order: Literal["little", "big"] = "little" if little else "big"

    def encode(value: float) -> int:
        if type(value) is not float:
            return encode_data({name: value}, signals, formats, True)
        return int.from_bytes(pack({name: to_raw(value)}), order)

    return encode


def _signal_range(signal, declared: bool = True) -> _Range:
    """Physical range a signal can carry: its raw integer range, clipped to its DBC min/max when
    `declared` (the command signal, whose value the gateway makes); the copied signals are the
    planner's own bits and are bounded only by what the output frame's bits can hold."""
    if signal.is_float:
        raw_lo, raw_hi = -math.inf, math.inf
    elif signal.is_signed:
        raw_lo, raw_hi = float(-(1 << (signal.length - 1))), float((1 << (signal.length - 1)) - 1)
    else:
        raw_lo, raw_hi = 0.0, float((1 << signal.length) - 1)
    a = raw_lo * signal.scale + signal.offset
    b = raw_hi * signal.scale + signal.offset
    low, high = min(a, b), max(a, b)
    if declared and signal.minimum is not None:
        low = max(low, signal.minimum)
    if declared and signal.maximum is not None:
        high = min(high, signal.maximum)
    return _Range(signal.name, low, high)


class RoleCodec:
    """Decode report frames into {role: SI value}; decode and re-encode the steering command."""

    def __init__(self, db: cantools.database.can.Database, roles: Mapping[str, tuple[str, str]],
                 enable_signal: str | None = "EN"):
        require_roles(roles)
        # role -> (message, signal name, SI factor)
        resolved: dict[str, tuple[cantools.database.can.Message, str, float]] = {}
        for role, (message_name, signal_name) in roles.items():
            rs = resolve_role(db, role, message_name, signal_name)
            resolved[role] = (db.get_message_by_name(message_name), signal_name, rs.si_factor)

        self.roles: tuple[str, ...] = tuple(resolved)
        self._in_message, self._in_signal, self._in_factor = resolved["command_in"]
        self._out_message, self._out_signal, self._out_factor = resolved["command_out"]
        self.command_in_id: int = self._in_message.frame_id
        self.command_out_id: int = self._out_message.frame_id
        self._in_length = self._in_message.length
        self._decode_in = _direct_decoder(self._in_message, (s.name for s in self._in_message.signals))
        self._out_length = self._out_message.length
        self._encode_out = self._out_message.encode     # (data, scaling, padding, strict)

        if enable_signal is not None and enable_signal not in self._in_message.signal_tree:
            raise UserError(f"roles.command_in: message {self._in_message.name} has no enable signal "
                            f"{enable_signal!r}")
        self._enable_signal = enable_signal

        # Output: every signal of command_out except the role signal comes from the planner's frame.
        check_command_copy(self._in_message, self._out_message, self._out_signal)
        self._copy_names: tuple[str, ...] = tuple(
            s.name for s in self._out_message.signals if s.name != self._out_signal)
        # A valid planner value past the DBC's declared range (SVEL raw 255 = 510 deg/s against the
        # DBC's 500) is copied as sent: the gateway does not judge the planner's other signals, and
        # refusing them would drop a valid command (the ECU decides what it accepts).
        self._copy_ranges: tuple[tuple[str, float, float], ...] = tuple(
            (r.name, r.low, r.high) for r in (_signal_range(s, declared=False)
                                              for s in self._out_message.signals if s.name != self._out_signal))
        out_range = _signal_range(self._out_message.get_signal_by_name(self._out_signal))
        # The role signal's range in SI (rad), for the strict check on u.
        self._u_low = out_range.low * self._out_factor
        self._u_high = out_range.high * self._out_factor
        self._same_message = self._in_message is self._out_message

        # Splice path: when every copied signal sits at the same bits with the same coding in both
        # messages, u is encoded by cantools into its own bits (encode_data with the role signal's
        # formats, as Message.encode does per signal) and OR-ed with the planner's payload masked to
        # the copied signals' bits. Bit-identical to a full re-encode (tests/test_codec.py), at about
        # a third of the cost; any layout difference falls back to the full cantools encode.
        u_signal = self._out_message.get_signal_by_name(self._out_signal)
        self._encode_u = _signal_encoder(u_signal, self._out_length)
        copied = [s for s in self._out_message.signals if s.name != self._out_signal]
        self._copy_mask = ~create_encode_decode_formats(copied, self._out_length).padding_mask \
            & ((1 << (8 * self._out_length)) - 1) if copied else 0
        self._splice = (self._in_length == self._out_length and not self._out_message.is_multiplexed()
                        and all(_same_coding(s, self._in_message.get_signal_by_name(s.name))
                                for s in copied))

        # Report frames: frame id -> (message, ((role, signal, factor), ...)). command_in is excluded:
        # it is decoded by decode_command, never as a report.
        reports: dict[int, list[tuple[str, str, float]]] = {}
        messages: dict[int, cantools.database.can.Message] = {}
        for role, (message, signal_name, factor) in resolved.items():
            if role in COMMAND_ROLES or message.frame_id == self.command_in_id:
                continue
            reports.setdefault(message.frame_id, []).append((role, signal_name, factor))
            messages[message.frame_id] = message
        self._reports = {fid: (messages[fid], tuple(entries), messages[fid].length)
                         for fid, entries in reports.items()}
        # Per report frame, cantools' decode of only the signals that carry a role (the others are
        # never read): the same bits through the same conversions, without scaling the rest, straight
        # to {role: SI value}.
        self._report_decoders = {
            fid: _direct_decoder(messages[fid], {signal for _, signal, _ in entries})
            for fid, entries in reports.items()}
        self._report_roles = {fid: _role_decoder(messages[fid], tuple(entries)) for fid, entries in reports.items()}
        self._report_needed = {fid: used_length(message) for fid, message in messages.items()}
        # Roles (e.g. desired_yaw_rate) that the planner sends inside its command frame.
        self._command_roles: tuple[tuple[str, str, float], ...] = tuple(
            (role, signal_name, factor) for role, (message, signal_name, factor) in resolved.items()
            if role not in COMMAND_ROLES and message.frame_id == self.command_in_id)
        self.report_ids: frozenset[int] = frozenset(self._reports)

    # ------------------------------------------------------------------------------------ decoding

    def decode_report(self, frame_id: int, data: bytes | bytearray) -> dict[str, float]:
        """{role: SI value} for every role carried by this report frame."""
        entry = self._reports.get(frame_id)
        if entry is None:
            raise FrameError("unknown_id", frame_id, "carries no configured role")
        message, roles, length = entry
        payload = data if type(data) is bytes else bytes(data)
        if len(payload) != length:
            fitted = fit_payload(payload, message.length, self._report_needed[frame_id])
            if fitted is None:
                raise FrameError("dlc", frame_id, f"{message.name} has {len(payload)} bytes, its signals use "
                                                  f"{self._report_needed[frame_id]}")
            payload = fitted
        fast = self._report_roles[frame_id]
        try:
            if fast is not None:
                return fast(payload)
            values = self._report_decoders[frame_id](payload)
        except Exception as exc:  # cantools raises DecodeError and bitstruct errors
            raise FrameError("decode", frame_id, f"{message.name}: {exc}") from None
        return {role: float(values[signal]) * factor for role, signal, factor in roles}

    def decode_command(self, data: bytes | bytearray) -> PlannerCommand:
        """The planner's command: u2 in rad, its enable bit, and every signal for re-encoding.

        Exactly the DBC's length (unlike reports): the gateway re-emits this frame, and a byte it does
        not know could not be carried into the compensated frame."""
        if len(data) != self._in_length:
            raise FrameError("dlc", self.command_in_id, f"{self._in_message.name} has {len(data)} bytes, "
                                                         f"expected {self._in_length}")
        if type(data) is not bytes:
            data = bytes(data)
        try:
            values = self._decode_in(data)
        except Exception as exc:
            raise FrameError("decode", self.command_in_id, f"{self._in_message.name}: {exc}") from None
        enable = self._enable_signal
        command = PlannerCommand(values[self._in_signal] * self._in_factor,
                                 True if enable is None else values[enable] != 0, values,
                                 _NO_ROLES, data)
        if self._command_roles:
            command = command._replace(roles={role: float(values[signal]) * factor
                                              for role, signal, factor in self._command_roles})
        return command

    # ------------------------------------------------------------------------------------ encoding

    def encode_command(self, u: float, command: PlannerCommand) -> bytes:
        """command_out payload: `u` (rad) in the role signal, every other signal copied by name."""
        if not (self._u_low <= u <= self._u_high):  # also rejects NaN
            raise FrameError("range", self.command_out_id,
                             f"{self._out_message.name}.{self._out_signal} = {u:.6g} rad is outside "
                             f"[{self._u_low:.6g}, {self._u_high:.6g}] rad")
        signals = command.signals
        splice = self._splice and command.data
        out = signals if splice else (
            dict(signals) if self._same_message else {name: signals[name] for name in self._copy_names})
        for name, low, high in self._copy_ranges:
            value = out[name]
            if not (low <= value <= high):
                raise FrameError("range", self.command_out_id,
                                 f"{self._out_message.name}.{name} = {value!r} is outside "
                                 f"[{low:g}, {high:g}]")
        if splice:
            raw_u = self._encode_u(u / self._out_factor)
            merged = (int.from_bytes(command.data, "big") & self._copy_mask) | raw_u
            return merged.to_bytes(self._out_length, "big")
        return self._encode_full(u, cast("dict[str, float]", out))   # a fresh dict on this path

    def _encode_full(self, u: float, out: dict[str, float]) -> bytes:
        """Full cantools encode of command_out (ranges already checked: strict=False)."""
        out[self._out_signal] = u / self._out_factor
        return self._encode_out(out, True, False, False)

    def signal_range_si(self) -> tuple[float, float]:
        """Range of u that command_out can carry, rad (for checking limits against the DBC)."""
        return self._u_low, self._u_high
