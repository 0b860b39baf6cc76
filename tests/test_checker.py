"""The independent output checker (gateway/checker.py): every rule at its bound and one step past,
the latch, the COUNT audit, and hypothesis properties over random command sequences and timings.

The invariants are recomputed here from the raw frames (integers of the DBC's 0.1 deg steps), not
taken from the module, so a wrong comparison in the checker fails these tests.
"""

from __future__ import annotations

import math

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbw_gateway.checker import LATCH_S, CheckerLimits, OutputChecker
from tests.conftest import DBC_PATH

DB = cantools.database.load_file(str(DBC_PATH), strict=True)
CMD_IN = DB.get_message_by_name("SteeringCmdPlanner")
CMD_OUT = DB.get_message_by_name("SteeringCmd")
STEP = math.radians(0.1)        # one raw count of SCMD, rad
DEG = math.pi / 180.0
LIMITS = CheckerLimits(max_correction_rad=60 * DEG, max_correction_rate_rad_s=400 * DEG,
                       max_command_rad=470 * DEG, staleness_s=0.1)
BASE = {"EN": 1, "CLEAR": 0, "IGNORE": 0, "QUIET": 1, "CMD_TYPE": 0, "SVEL": 100, "COUNT": 0}


def frame(message, scmd_raw: int, **signals) -> bytes:
    values = {**BASE, **signals, "SCMD": scmd_raw}
    return message.encode(values, scaling=False, strict=False)


def checker(limits: CheckerLimits = LIMITS, counter: str | None = "COUNT") -> OutputChecker:
    return OutputChecker(CMD_IN, CMD_OUT, "SCMD", "SCMD", limits, counter_signal=counter)


def check(c: OutputChecker, u2_raw: int, u_raw: int, received: float, now: float, *,
          passthrough: bool = False, out_signals: dict | None = None, **signals) -> str | None:
    return c.check(frame(CMD_IN, u2_raw, **signals), frame(CMD_OUT, u_raw, **{**signals, **(out_signals or {})}),
                   received, now, planner_seq=seq(received), command_time=now, passthrough=passthrough)


def seq(received: float) -> int:
    """The tests number planner frames by their receive time (µs): same time, same frame."""
    return round(received * 1e6)


# --------------------------------------------------------------------------------- construction


def test_refuses_command_signals_it_cannot_read():
    bad_unit = cantools.database.can.Signal("SCMD", 0, 16, is_signed=True, unit="m",
                                            conversion=cantools.database.conversion.LinearConversion(0.1, 0, False))
    msg = cantools.database.can.Message(0x70, "X", 8, [bad_unit])
    with pytest.raises(ValueError, match="^command signal unit 'm': the checker reads deg or rad$"):
        OutputChecker(msg, CMD_OUT, "SCMD", "SCMD", LIMITS, counter_signal=None)
    offset = cantools.database.can.Signal("SCMD", 0, 16, is_signed=True, unit="deg",
                                          conversion=cantools.database.conversion.LinearConversion(0.1, 1, False))
    msg = cantools.database.can.Message(0x70, "X", 8, [offset])
    with pytest.raises(ValueError, match="^the checker reads command signals without an offset$"):
        OutputChecker(msg, CMD_OUT, "SCMD", "SCMD", LIMITS, counter_signal=None)


def test_reads_rad_signals():
    rad = cantools.database.can.Signal("U", 0, 16, is_signed=True, unit="rad",
                                       conversion=cantools.database.conversion.LinearConversion(0.001, 0, False))
    msg_in = cantools.database.can.Message(0x70, "I", 2, [rad])
    msg_out = cantools.database.can.Message(0x71, "O", 2, [rad])
    c = OutputChecker(msg_in, msg_out, "U", "U", LIMITS, counter_signal=None)
    u2 = msg_in.encode({"U": 100}, scaling=False)
    assert c.check(u2, msg_out.encode({"U": 110}, scaling=False), 0.0, 0.0, planner_seq=0, command_time=0.0) is None   # 0.01 rad
    c.audit_counter(u2)                                                                # no counter: no-op
    assert c.counters.count_repeats == 0
    u1_too_big = round(LIMITS.max_correction_rad / 0.001) + 2
    assert c.check(u2, msg_out.encode({"U": 100 + u1_too_big}, scaling=False), 1.0, 1.0, planner_seq=1, command_time=1.0) == "size"
    c = OutputChecker(msg_in, msg_out, "U", "U", LIMITS, counter_signal=None)
    assert c.check(u2, msg_out.encode({"U": 1100}, scaling=False), 2.0, 2.0, planner_seq=2, command_time=2.0) is None  # 1.0 rad


def test_reads_degree_sign_units_and_ignores_value_tables():
    """A DBC may write the unit as ° and give values names (VAL_): the checker reads raw bits."""
    conv = cantools.database.conversion.NamedSignalConversion(0.1, 0, {0x7FFF: "SNA"}, False)
    scmd = cantools.database.can.Signal("SCMD", 0, 16, is_signed=True, unit="°", conversion=conv)
    en = cantools.database.can.Signal("EN", 16, 1, unit="",
                                      conversion=cantools.database.conversion.NamedSignalConversion(
                                          1, 0, {0: "OFF", 1: "ON"}, False))
    count = cantools.database.can.Signal("COUNT", 56, 8, unit="",
                                         conversion=cantools.database.conversion.NamedSignalConversion(
                                             1, 0, {0: "ZERO"}, False))
    msg = cantools.database.can.Message(0x70, "C", 8, [scmd, en, count])
    c = OutputChecker(msg, msg, "SCMD", "SCMD", LIMITS, counter_signal="COUNT")
    planner = msg.encode({"SCMD": 0x7FFF, "EN": 1, "COUNT": 0}, scaling=False)
    assert c.check(planner, planner, 1.0, 1.0, planner_seq=1, command_time=1.0) is None
    out = msg.encode({"SCMD": 100, "EN": 1, "COUNT": 0}, scaling=False)
    assert c.check(msg.encode({"SCMD": 0, "EN": 1, "COUNT": 0}, scaling=False), out, 2.0, 2.0, planner_seq=2, command_time=2.0) is None
    assert c.check(msg.encode({"SCMD": 0, "EN": 1, "COUNT": 0}, scaling=False), msg.encode(
        {"SCMD": 700, "EN": 1, "COUNT": 0}, scaling=False), 3.0, 3.0, planner_seq=3, command_time=3.0) == "size"   # 70 deg
    c.audit_counter(msg.encode({"SCMD": 0, "EN": 1, "COUNT": 0}, scaling=False))
    c.audit_counter(msg.encode({"SCMD": 0, "EN": 1, "COUNT": 0}, scaling=False))
    assert c.counters.count_repeats == 1


# --------------------------------------------------------------------------------- each rule


def test_a_fresh_honest_frame_passes_and_counts():
    c = checker()
    assert check(c, 100, 110, received=10.0, now=10.0) is None
    assert check(c, 100, 110, received=10.05, now=10.05) is None
    assert check(c, 100, 100, received=10.0, now=10.1) == "duplicate"
    assert check(c, 100, 100, received=10.0, now=10.2) == "stale"
    assert c.status() == {"checked": 4, "passed": 2, "violations": 2, "count_repeats": 0, "count_skips": 0,
                          "by_reason": {"duplicate": 1, "stale": 1}}


def test_stale_planner_frame_is_refused_at_the_staleness_limit():
    c = checker(CheckerLimits(max_correction_rad=60 * DEG, max_correction_rate_rad_s=400 * DEG,
                              max_command_rad=470 * DEG, staleness_s=0.125))   # binary-exact times
    assert check(c, 100, 100, received=10.0, now=10.125 + 1e-6) == "stale"
    assert check(c, 100, 100, received=10.0, now=math.nan) == "stale"
    assert check(c, 100, 100, received=10.0, now=10.125) is None
    assert c.status()["by_reason"] == {"stale": 2}
    # a stale refusal does not latch: the next compensated frame passes
    assert check(c, 100, 120, received=10.25, now=10.25) is None


def test_a_planner_frame_is_answered_at_most_once():
    c = checker()
    assert check(c, 100, 100, received=10.0, now=10.0) is None
    assert check(c, 100, 100, received=10.0, now=10.01) == "duplicate"
    assert check(c, 100, 100, received=9.99, now=10.01) == "duplicate"     # an older one
    assert check(c, 100, 100, received=10.02, now=10.02) is None
    fresh = checker()                    # frame numbers start at 0: a negative one is never fresh
    assert fresh.check(frame(CMD_IN, 0), frame(CMD_OUT, 0), 1.0, 1.0, planner_seq=-1, command_time=1.0) == "duplicate"
    # stale and duplicate refuse the frame without latching: the next honest frame passes
    assert check(c, 100, 150, received=10.07, now=10.07) is None


@pytest.mark.parametrize("name,value", [("EN", 0), ("CLEAR", 1), ("IGNORE", 1), ("QUIET", 0), ("CMD_TYPE", 1),
                                        ("SVEL", 101), ("COUNT", 1)])
def test_every_other_signal_must_be_the_planners(name, value):
    c = checker()
    assert check(c, 100, 100, 1.0, 1.0, out_signals={name: value}) == "signals"


def test_an_unreadable_frame_is_a_signals_violation():
    c = checker()
    assert c.check(frame(CMD_IN, 100), b"\x00\x01", 1.0, 1.0, planner_seq=1, command_time=1.0) == "signals"


def test_size_bound_and_one_step_past():
    c = checker(CheckerLimits(max_correction_rad=10 * DEG, max_correction_rate_rad_s=1e6,
                              max_command_rad=470 * DEG, staleness_s=0.1))
    assert check(c, 0, 101, 1.0, 1.0) is None           # 10.1 deg: the bound plus one quantisation step
    c = checker(CheckerLimits(max_correction_rad=10 * DEG, max_correction_rate_rad_s=1e6,
                              max_command_rad=470 * DEG, staleness_s=0.1))
    assert check(c, 0, 102, 1.0, 1.0) == "size"
    c = checker(CheckerLimits(max_correction_rad=10 * DEG, max_correction_rate_rad_s=1e6,
                              max_command_rad=470 * DEG, staleness_s=0.1))
    assert check(c, 0, -102, 1.0, 1.0) == "size"


def test_cap_limits_the_correction_never_the_planner():
    limits = CheckerLimits(max_correction_rad=60 * DEG, max_correction_rate_rad_s=1e6,
                           max_command_rad=100 * DEG, staleness_s=0.1)
    c = checker(limits)
    assert check(c, 990, 1001, 1.0, 1.0) is None          # 100.1 deg: cap + one step
    assert check(c, 990, 1002, 1.1, 1.1) == "cap"
    c = checker(limits)
    assert check(c, -990, -1002, 1.0, 1.0) == "cap"
    c = checker(limits)
    assert check(c, 1500, 1500, 1.0, 1.0) is None         # the planner's own 150 deg passes
    assert check(c, 1500, 1501, 1.1, 1.1) is None         # |u| ≤ |u2| + one step
    assert check(c, 1500, 1490, 1.2, 1.2) is None         # a correction back towards the cap
    c = checker(limits)
    assert check(c, 1500, 1502, 1.0, 1.0) == "cap"


def test_rate_per_second_of_real_time():
    c = checker()   # 400 deg/s: 2 deg in 5 ms
    assert check(c, 0, 0, 1.0, 1.0) is None
    assert check(c, 0, 21, 1.005, 1.005) is None      # 2.1 deg: 2 deg + one step
    assert check(c, 0, 43, 1.010, 1.010) == "rate"    # 2.2 deg more in 5 ms
    c = checker()
    assert check(c, 0, 0, 1.0, 1.0) is None
    assert check(c, 0, -21, 1.005, 1.005) is None
    assert check(c, 0, -43, 1.010, 1.010) == "rate"
    # the first frame after start has had all the time in the world: only the size bound applies
    c = checker()
    assert check(c, 0, 600, 1.0, 1.0) is None


def test_the_correction_may_shrink_at_once_but_not_jump_across_zero():
    c = checker()
    assert check(c, 0, 0, 1.0, 1.0) is None
    for i in range(1, 11):                              # ramp to 20 deg at the rate limit
        assert check(c, 0, 20 * i, 1.0 + 0.005 * i, 1.0 + 0.005 * i) is None
    assert check(c, 0, 50, 1.06, 1.06) is None          # 20 → 5 deg in one frame: towards zero
    assert check(c, 0, -30, 1.065, 1.065) == "rate"     # 5 → -3 deg: across zero, past one step
    for sign in (1, -1):                                # ±20 deg → 0 at once
        c = checker()
        for i in range(0, 11):
            assert check(c, 0, sign * 20 * i, 2.0 + 0.005 * i, 2.0 + 0.005 * i) is None
        assert check(c, 0, 0, 2.06, 2.06) is None


def test_the_rate_reference_is_the_last_correction_passed():
    slow = CheckerLimits(max_correction_rad=60 * DEG, max_correction_rate_rad_s=1 * DEG, max_command_rad=470 * DEG,
                         staleness_s=0.1)
    c = checker(slow)     # 1 deg/s: 0.001 deg per ms, plus one 0.1 deg step
    assert check(c, 0, 0, 1.0, 1.0) is None
    assert check(c, 0, 1, 1.001, 1.001) is None          # 0.1 deg
    assert check(c, 0, 2, 1.002, 1.002) is None          # 0.2 deg: one step from 0.1
    assert check(c, 0, 4, 1.003, 1.003) == "rate"        # 0.4 deg: two steps from 0.2


def test_after_the_latch_the_correction_ramps_in_from_zero():
    slow = CheckerLimits(max_correction_rad=60 * DEG, max_correction_rate_rad_s=1 * DEG, max_command_rad=470 * DEG,
                         staleness_s=0.1)
    c = checker(slow)
    t = 1.0
    for raw in range(0, 201):                             # ramp to 20 deg at 1 deg/s, 0.1 deg a frame
        assert check(c, 0, raw, t, t) is None
        t += 0.1
    assert check(c, 0, 700, t, t) == "size"               # violation: latched, reference zero now
    t += LATCH_S + 0.01
    assert check(c, 0, 200, t, t) == "rate"               # 20 deg again is a jump from zero


def test_pass_through_must_be_the_planners_command():
    c = checker()
    assert check(c, 100, 100, 1.0, 1.0, passthrough=True) is None
    assert check(c, 100, 101, 1.1, 1.1, passthrough=True) == "signals"


def test_a_violation_latches_pass_through_then_ramps_in_from_zero():
    c = checker()
    assert check(c, 0, 0, 1.0, 1.0) is None
    assert check(c, 0, 700, 1.05, 1.05) == "size"
    assert c.latched(1.05) and c.latched(1.05 + LATCH_S - 1e-6) and not c.latched(1.05 + LATCH_S)
    # the loop sends the planner's frame: it passes, compensated frames are refused while latched
    assert check(c, 0, 0, 1.05, 1.05, passthrough=True) is None
    assert check(c, 0, 1, 1.10, 1.10) == "latched"       # even one step of correction
    assert check(c, 0, 0, 1.15, 1.15) is None
    t = 1.15 + LATCH_S
    assert check(c, 0, 0, t, t) is None
    assert check(c, 0, 21, t + 0.005, t + 0.005) is None   # ramps in from zero at the rate
    assert check(c, 0, 400, t + 0.010, t + 0.010) == "rate"
    c = checker()                                          # the latch ends exactly LATCH_S after
    assert check(c, 0, 700, 2.0, 2.0) == "size"
    assert check(c, 0, 10, 2.0 + LATCH_S, 2.0 + LATCH_S) is None


def test_a_reload_hands_the_stream_state_to_the_new_checker():
    c = checker()
    assert check(c, 0, 0, 1.0, 1.0) is None
    assert check(c, 0, 700, 1.05, 1.05) == "size"
    c.audit_counter(frame(CMD_IN, 0, COUNT=5))
    new = checker()
    new.inherit(c)
    assert new.latched(1.5) and new.counters is c.counters
    assert check(new, 0, 10, 1.1, 1.1) == "latched"           # the latch carried over
    new.audit_counter(frame(CMD_IN, 0, COUNT=5))
    assert new.counters.count_repeats == 1                    # so did the counter's last value
    fresh = checker()
    fresh.inherit(checker())
    assert check(fresh, 0, 0, 1.0, 1.0) is None
    assert check(fresh, 0, 0, 1.0, 1.0) == "duplicate"       # and the frame numbers
    n = checker()
    assert check(n, 0, 0, 5.0, 5.0) is None
    m = checker()
    m.inherit(n)
    assert check(m, 0, 0, 5.0, 5.0) == "duplicate"
    assert check(m, 0, 60, 5.005, 5.005) == "rate"      # the rate reference too (6 deg in 5 ms)


def test_count_audit_counts_repeats_and_skips_with_wrap():
    c = checker()
    for count in (254, 255, 0, 1, 1, 3, 4, 4, 9):
        c.audit_counter(frame(CMD_IN, 0, COUNT=count))
    assert (c.counters.count_repeats, c.counters.count_skips) == (2, 2)
    c.audit_counter(b"\x00")              # unreadable: ignored
    assert (c.counters.count_repeats, c.counters.count_skips) == (2, 2)
    c = checker(counter="NOT_A_SIGNAL")     # a DBC without a counter: nothing to audit
    c.audit_counter(frame(CMD_IN, 0, COUNT=1))
    c.audit_counter(frame(CMD_IN, 0, COUNT=1))
    assert c.counters.count_repeats == 0


# --------------------------------------------------------------------------------- properties


def _max_raw(rad: float) -> int:
    return int(rad / STEP)


@st.composite
def sequences(draw):
    """Random planner commands, candidate outputs (honest or hostile), signal tampering and timings."""
    n = draw(st.integers(1, 40))
    steps = []
    for _ in range(n):
        steps.append((
            draw(st.floats(0.0, 0.2)),                              # time since the previous frame, s
            draw(st.floats(0.0, 0.2)),                              # queue age of the planner frame, s
            draw(st.integers(-5000, 5000)),                         # u2 raw (0.1 deg)
            draw(st.integers(-2000, 2000)),                         # u1 candidate raw
            draw(st.sampled_from([None, "EN", "COUNT", "SVEL"])),   # a tampered signal
            draw(st.booleans()),                                    # answer the same planner frame again
            draw(st.booleans()),                                    # marked pass-through
        ))
    limits = CheckerLimits(max_correction_rad=draw(st.floats(0.01, 1.5)),
                           max_correction_rate_rad_s=draw(st.floats(0.1, 10.0)),
                           max_command_rad=draw(st.floats(0.5, 9.0)), staleness_s=draw(st.floats(0.01, 0.15)))
    return limits, steps


@settings(max_examples=300, deadline=None)
@given(sequences())
def test_every_accepted_frame_keeps_the_invariants(case):
    limits, steps = case
    c = checker(limits)
    now = 100.0
    received = now
    last_accepted: tuple[float, float, float] | None = None      # (planner stamp, now, u1)
    latched_until = -math.inf
    for dt, age, u2_raw, u1_raw, tamper, repeat, passthrough in steps:
        now += dt
        if not repeat:
            received = now - age
        u_raw = max(-32768, min(32767, u2_raw + u1_raw))
        planner = frame(CMD_IN, u2_raw, COUNT=int(received * 1000) % 256)
        out_signals = {tamper: 1 - BASE[tamper] if tamper == "EN" else (BASE[tamper] + 1) % 256} if tamper else {}
        out = frame(CMD_OUT, u_raw, COUNT=int(received * 1000) % 256, **out_signals) if tamper != "COUNT" else \
            frame(CMD_OUT, u_raw, COUNT=(int(received * 1000) + 1) % 256)
        reason = c.check(planner, out, received, now, planner_seq=seq(received), command_time=now,
                         passthrough=passthrough)
        u1 = (u_raw - u2_raw) * STEP
        u = u_raw * STEP
        if reason is not None:
            if reason not in ("stale", "duplicate"):
                latched_until = now + LATCH_S
                # the loop sends the planner's own frame instead: the reference is zero from now
                last_accepted = (last_accepted[0] if last_accepted else -math.inf, now, 0.0)
            continue
        # accepted: every promise holds, recomputed from the raw frames
        assert now - received <= limits.staleness_s
        assert CMD_OUT.decode(out, scaling=False)["COUNT"] == CMD_IN.decode(planner, scaling=False)["COUNT"]
        assert tamper is None
        assert abs(u1) <= limits.max_correction_rad + STEP + 1e-12
        assert abs(u) <= max(limits.max_command_rad, abs(u2_raw * STEP)) + STEP + 1e-12
        if passthrough or now < latched_until:
            assert abs(u1) < STEP
        if last_accepted is not None:
            stamp, t_prev, u1_prev = last_accepted
            assert received > stamp
            step = limits.max_correction_rate_rad_s * (now - t_prev) + STEP + 1e-12
            assert min(u1_prev - step, 0.0) <= u1 <= max(u1_prev + step, 0.0)
        last_accepted = (received, now, 0.0 if abs(u1) < STEP / 2 else u1)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.floats(0.001, 0.1), st.integers(-3000, 3000), st.floats(-1.0, 1.0)),
                min_size=1, max_size=60))
def test_an_honest_gate_is_never_refused(steps):
    """No false alarms: u1 within size, cap and per-second rate (as the gate makes it) always passes."""
    limits = LIMITS
    c = checker(limits)
    now, u1_prev = 50.0, 0.0
    for dt, u2_raw, wish in steps:
        now += dt
        step = limits.max_correction_rate_rad_s * dt
        u1 = max(u1_prev - step, min(u1_prev + step, wish * limits.max_correction_rad))
        u2 = u2_raw * STEP
        cap = max(limits.max_command_rad, abs(u2))
        u = max(-cap, min(cap, u2 + u1))
        u_raw = round(u / STEP)
        reason = c.check(frame(CMD_IN, u2_raw), frame(CMD_OUT, u_raw), now, now, planner_seq=seq(now), command_time=now)
        assert reason is None, (reason, u1, u2)
        u1_prev = u - u2


def test_processing_jitter_does_not_fake_a_rate_violation():
    """The rate is judged on the times the core stamped the commands with, not on when each frame
    happened to be checked: 20 deg in 50 ms of commands (400 deg/s) passes although the two checks
    were only 41 ms apart."""
    c = checker()
    assert c.check(frame(CMD_IN, 0), frame(CMD_OUT, 0), 1.0, 1.010, planner_seq=1, command_time=1.0) is None
    assert c.check(frame(CMD_IN, 0), frame(CMD_OUT, 200), 1.05, 1.051, planner_seq=2, command_time=1.05) is None
    assert c.check(frame(CMD_IN, 0), frame(CMD_OUT, 410), 1.10, 1.101, planner_seq=3, command_time=1.10) == "rate"


def test_the_audited_planner_frame_is_read_once_and_only_for_the_same_payload(monkeypatch):
    """check() reuses audit_counter's decode of the same payload, never another frame's."""
    c = checker()
    planner = frame(CMD_IN, 100, COUNT=7)
    c.audit_counter(bytearray(planner))                   # the loop hands python-can's bytearray
    reads: list[bytes] = []
    # count cantools' decodes on the checker's own message objects (the compiled checker binds its
    # module functions early, so the count is taken below it, where both builds call)
    for message in {id(c._in): c._in, id(c._out): c._out}.values():
        def counting(data, *args, _original=message.decode, **kwargs):
            reads.append(bytes(data))
            return _original(data, *args, **kwargs)
        monkeypatch.setattr(message, "decode", counting)
    assert c.check(bytearray(planner), frame(CMD_OUT, 100, COUNT=7), 1.0, 1.0, planner_seq=1,
                   command_time=1.0, passthrough=True) is None
    assert reads == [frame(CMD_OUT, 100, COUNT=7)]        # the planner frame came from the audit
    other = frame(CMD_IN, 0, COUNT=8)                     # a different payload: decoded on its own
    assert c.check(other, frame(CMD_OUT, 100, COUNT=8), 1.05, 1.05, planner_seq=2, command_time=1.05) is None
    assert reads[1:] == [other, frame(CMD_OUT, 100, COUNT=8)]
    # and judged on its own bits: the audited frame's COUNT 7 would pass here, its own COUNT 8 does not
    assert c.check(other, frame(CMD_OUT, 0, COUNT=7), 1.1, 1.1, planner_seq=3, command_time=1.1) == "signals"
