"""The independent output checker: the last line before a steering frame reaches the ECU.

Why a second check: the safety gate (gateway/safety.py) bounds the correction inside the core, but a
bug in the core, the gate, the codec or the loop could still put a frame on the bus that breaks the
promises. Like panda's safety model, which re-checks openpilot's output in separate firmware, this
module re-checks every outgoing command frame from the frames themselves: it decodes the planner's
frame and the outgoing frame with cantools on its own and shares no code with the gate, the core or
the codec. It is small on purpose, so it can be read in one sitting and mutation-tested completely.

A frame passes only if all of these hold (quantities are steering-wheel angles, rad):

* it answers a planner frame received at most `staleness_s` ago, newer than the one answered last
  (`stale`, `duplicate`): the gateway never originates, repeats or reorders a command;
* every signal other than the command signal is bit-for-bit the planner's (EN, COUNT, SVEL, ...;
  `signals`);
* u is finite and |u − u2| ≤ max_correction (`size`);
* |u| ≤ max(max_command, |u2|): the correction never pushes the command past the cap, and the cap
  never clips the planner's own command (`cap`);
* the correction u1 = u − u2 moves away from zero by at most max_correction_rate × the real time
  between the planner command it answers and the one answered last (on the clock the core stamps
  commands with, so processing jitter cannot fake a violation); it may always shrink towards zero,
  and it may not jump across zero (`rate`). The gate allows at most that (it caps a gap at one
  period), so an honest gate is never refused (tests/test_checker.py).

Each bound allows one quantisation step of the command signal (the DBC's scale): both u and u2 are
read back from their frames, so u1 carries up to half a step of rounding in each.

On a violation the loop sends the planner's own frame instead (pass-through, reason `checker`) and
the checker latches: for LATCH_S every frame must be a pass-through, after which the correction must
ramp in from zero again. Pass-through frames are checked too (freshness, duplicates, signals).

COUNT (the rolling counter) is audited, not enforced: repeats and skips are counted and reported,
but the frame is still forwarded with the planner's counter. The ECU is the authority on its
counter (Dataspeed disengages when it stops incrementing); the gateway copies it bit-exactly so the
ECU's own check sees the planner's true sequence, and refusing frames here would only add drop-outs
the ECU already handles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import cast

import cantools

# After a violation every frame is a pass-through for this long. 1 s is 20 commands at 20 Hz,
# 50 at 50 Hz: long enough that a fault repeating every cycle shows as one latched episode in
# telemetry, not a chatter of single frames, and short against a drive.
LATCH_S = 1.0

# Float slack on every bound (rad): frame values are integers times a binary-inexact scale, so a
# value exactly at a bound may land a few ulps past it. 1e-9 rad is 6e-8 deg, far below any step.
FLOAT_SLACK_RAD = 1e-9

REASONS = ("stale", "duplicate", "signals", "size", "cap", "rate", "latched")


@dataclass(frozen=True)
class CheckerLimits:
    """The checker's own copy of the bounds (SI), taken from the config, not from the gate."""

    max_correction_rad: float
    max_correction_rate_rad_s: float
    max_command_rad: float
    staleness_s: float


@dataclass
class CheckerCounters:
    checked: int = 0
    passed: int = 0
    violations: int = 0
    count_repeats: int = 0
    count_skips: int = 0
    by_reason: dict[str, int] = field(default_factory=dict)


class OutputChecker:
    """Checks each outgoing command frame against the planner frame it answers."""

    def __init__(self, command_in: cantools.database.can.Message, command_out: cantools.database.can.Message,
                 command_signal_in: str, command_signal_out: str, limits: CheckerLimits, *,
                 counter_signal: str | None):
        self._in = command_in
        self._out = command_out
        self._sig_in = command_signal_in
        self._sig_out = command_signal_out
        self.limits = limits
        out_signal = command_out.get_signal_by_name(command_signal_out)
        in_signal = command_in.get_signal_by_name(command_signal_in)
        # rad per raw count of each frame's command signal (DBC scale × unit); offsets are refused.
        if in_signal.offset or out_signal.offset:
            raise ValueError("the checker reads command signals without an offset")
        self._in_rad = in_signal.scale * _rad_per_unit(in_signal.unit)
        self._out_rad = out_signal.scale * _rad_per_unit(out_signal.unit)
        # one quantisation step of either command signal, rad
        self._step_rad = max(abs(self._in_rad), abs(self._out_rad))
        self._other = tuple(s.name for s in command_out.signals if s.name != command_signal_out)
        # (name, modulo): the counter wraps at its bit width (Dataspeed COUNT: 8 bits, 255 → 0)
        self._counter: tuple[str, int] | None = None
        for signal in command_in.signals:
            if signal.name == counter_signal:
                self._counter = (signal.name, 1 << signal.length)
        self.counters = CheckerCounters()
        self._last_seq = -1                     # number of the planner frame last answered
        self._last: tuple[float, float] | None = None   # (time, u1) of the last frame passed
        self._latched_until = -math.inf
        self._last_count: int | None = None
        # (payload, raw signals) of the planner frame audit_counter read last: check() of the same
        # payload reuses that decode (the frame is read once per command, not twice)
        self._audited: tuple[bytes | None, dict[str, int]] = (None, {})

    # --------------------------------------------------------------------------------- auditing

    def audit_counter(self, planner_data: bytes | bytearray) -> None:
        """Count COUNT repeats and skips of the planner's command stream (called per planner frame)."""
        if self._counter is None:
            return
        name, modulo = self._counter
        try:
            data = bytes(planner_data)
            raw = _raw(self._in, data)
            self._audited = (data, raw)
            count = int(raw[name])
        except Exception:   # an unreadable frame has no counter to audit (the codec counts it)
            return
        last = self._last_count
        self._last_count = count
        if last is None:
            return
        if count == last:
            self.counters.count_repeats += 1
        elif count != (last + 1) % modulo:
            self.counters.count_skips += 1

    # --------------------------------------------------------------------------------- checking

    def check(self, planner_data: bytes | bytearray, out_data: bytes | bytearray, planner_received: float,
              now: float, *, planner_seq: int, command_time: float, passthrough: bool = False) -> str | None:
        """None if `out_data` may be sent in answer to `planner_data`, else the violated rule.

        `planner_received` (when the planner frame was on the bus) and `now` are on one monotonic
        clock (s): freshness. `command_time` is the time the core was given for this command: the
        rate's time base. `planner_seq` numbers the planner's command frames as they were received
        (the loop counts them), so an answer to a frame already answered, or to an older one, is
        refused. `passthrough` says the frame is meant to be the planner's own command (the checker
        verifies that it is).
        """
        counters = self.counters
        counters.checked += 1
        reason = self._violation(planner_data, out_data, planner_received, now, planner_seq, command_time,
                                 passthrough)
        if reason is None:
            counters.passed += 1
            return None
        counters.violations += 1
        counters.by_reason[reason] = counters.by_reason.get(reason, 0) + 1
        if reason not in ("stale", "duplicate"):
            # A bad compensated frame: block it and latch pass-through. The loop sends the planner's
            # own frame now, so the correction's reference is zero from this instant. (A stale or
            # repeated answer is refused alone: nothing is sent, nothing else changes.)
            self._latched_until = now + LATCH_S
            self._last = (command_time, 0.0)
        return reason

    def _violation(self, planner_data: bytes | bytearray, out_data: bytes | bytearray, planner_received: float,
                   now: float, planner_seq: int, command_time: float, passthrough: bool) -> str | None:
        lim = self.limits
        if not (now - planner_received <= lim.staleness_s):   # also refuses NaN times
            return "stale"
        if planner_seq <= self._last_seq:
            return "duplicate"
        try:
            planner = bytes(planner_data)
            audited, p = self._audited
            if planner != audited:
                p = _raw(self._in, planner)
            o = _raw(self._out, out_data)
        except Exception:   # cantools' DecodeError and bitstruct's errors: a frame we cannot read
            return "signals"
        for name in self._other:
            if p.get(name) != o[name]:
                return "signals"
        u2 = p[self._sig_in] * self._in_rad
        u = o[self._sig_out] * self._out_rad
        u1 = u - u2
        tol = self._step_rad + FLOAT_SLACK_RAD
        # u1 is a whole number of quantisation steps (equal scales) or within half a step of one:
        # "no correction" is |u1| below half a step
        if passthrough and abs(u1) > 0.5 * tol:
            return "signals"    # a pass-through that is not the planner's command
        if now < self._latched_until and abs(u1) > 0.5 * tol:
            return "latched"
        if not (abs(u1) <= lim.max_correction_rad + tol):    # also refuses NaN
            return "size"
        if abs(u) > max(lim.max_command_rad, abs(u2)) + tol:
            return "cap"
        if self._last is not None:
            t_last, u1_last = self._last
            step = lim.max_correction_rate_rad_s * (command_time - t_last) + tol
            if not (min(u1_last - step, 0.0) <= u1 <= max(u1_last + step, 0.0)):
                return "rate"
        self._last_seq = planner_seq
        self._last = (command_time, u1)
        return None

    def inherit(self, old: OutputChecker) -> None:
        """Take over another checker's stream state and counters (a reload swaps in new limits)."""
        self.counters = old.counters
        self._last_seq = old._last_seq
        self._last = old._last
        self._latched_until = old._latched_until
        self._last_count = old._last_count

    def latched(self, now: float) -> bool:
        """True while a violation's pass-through latch holds."""
        return now < self._latched_until

    def status(self) -> dict[str, int | dict[str, int]]:
        c = self.counters
        return {"checked": c.checked, "passed": c.passed, "violations": c.violations,
                "count_repeats": c.count_repeats, "count_skips": c.count_skips,
                "by_reason": dict(c.by_reason)}


def _raw(message: cantools.database.can.Message, data: bytes | bytearray) -> dict[str, int]:
    """Every signal's raw integer (no scaling, no choices): the checker compares bits, not values."""
    values = message.decode(bytes(data), decode_choices=False, scaling=False)
    return cast(dict[str, int], values)


def _rad_per_unit(unit: str | None) -> float:
    """The checker reads only angle units; anything else is a configuration the loop refuses."""
    if unit in ("deg", "°"):
        return math.pi / 180.0
    if unit == "rad":
        return 1.0
    raise ValueError(f"command signal unit {unit!r}: the checker reads deg or rad")
