"""The safety gate: boundary tests at every limit and just past it, across a speed grid, and properties.

Expected limits are recomputed here from the physics (kinematic bicycle model), not taken from the
module, so a wrong formula in gateway/safety.py fails these tests.
"""

from __future__ import annotations

import dataclasses
import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbw_gateway.safety import (
    INPUT_RANGE_MARGIN,
    MAX_CORRECTION_LAT_JERK_M_S3,
    MAX_PLAUSIBLE_E_HAT_RAD,
    RESIDUAL_MIN_SAMPLES,
    RESIDUAL_RELATIVE_LIMIT,
    RESIDUAL_RMS_LIMIT_RAD,
    SPEED_MARGIN_M_S,
    InputRangeCheck,
    OutputLimiter,
    ResidualMonitor,
    SafetyGate,
    SafetyLimits,
    check_prediction,
)
from tests.onnx_models import make_metadata


def same_bits(a: float, b: float) -> bool:
    """a is b's value to the bit (NaN included): what "the planner's command unchanged" means; not `is`,
    which a compiled build (unboxed floats) does not keep."""
    return struct.pack("<d", a) == struct.pack("<d", b)

DEG = math.pi / 180.0
T = 0.05
L = 2.85
RATIO = 14.8
SPEEDS = (0.0, 1.0, 5.0, 8.33, 15.0, 25.0, 40.0)   # m/s
EPS = 1e-9                                          # "one unit past" the limit, rad

LIMITS = SafetyLimits(max_correction_rad=60 * DEG, max_correction_rate_rad_s=400 * DEG,
                      max_command_rad=470 * DEG, max_lateral_accel_m_s2=5.0, staleness_s=0.1)


def limiter(limits: SafetyLimits = LIMITS, jerk: float = MAX_CORRECTION_LAT_JERK_M_S3) -> OutputLimiter:
    return OutputLimiter(limits, period_s=T, wheelbase_m=L, steer_ratio=RATIO, max_lateral_jerk_m_s3=jerk)


def loose(**changes) -> SafetyLimits:
    """Limits with everything but the ones under test out of the way."""
    base = dict(max_correction_rad=100.0, max_correction_rate_rad_s=1e6, max_command_rad=100.0,
                max_lateral_accel_m_s2=1e6, staleness_s=0.1)
    base.update(changes)
    return SafetyLimits(**base)


def v_eff(speed: float) -> float:
    return abs(speed) + SPEED_MARGIN_M_S


def lat_accel(u: float, speed: float) -> float:
    return v_eff(speed) ** 2 * math.tan(u / RATIO) / L


def lat_angle_limit(a_max: float, speed: float) -> float:
    return RATIO * math.atan(a_max * L / v_eff(speed) ** 2)


def rate_limit(magnitude: float, speed: float, limits: SafetyLimits) -> float:
    """|du1/dt| allowed (rad/s): the configured rate, tightened by the lateral jerk at |u| = magnitude."""
    delta = min(magnitude / RATIO, 0.49 * math.pi)
    jerk_rate = MAX_CORRECTION_LAT_JERK_M_S3 * L * RATIO * math.cos(delta) ** 2 / v_eff(speed) ** 2
    return min(limits.max_correction_rate_rad_s, jerk_rate)


def step_at_t(limiter_or_gate, u2: float, u1: float, speed: float, dt: float = T):
    """One command `dt` after the limiter's last one (the first after a reset at t = 0)."""
    lim = limiter_or_gate.output if isinstance(limiter_or_gate, SafetyGate) else limiter_or_gate
    now = lim.t_prev + dt if math.isfinite(lim.t_prev) else 0.0
    return limiter_or_gate.apply(u2, u1, speed, now)


# ------------------------------------------------------------------------------ limits object


def test_limits_must_be_positive_and_finite():
    for field in ("max_correction_rad", "max_correction_rate_rad_s", "max_command_rad",
                  "max_lateral_accel_m_s2", "staleness_s"):
        for bad in (0.0, -1.0, math.nan, math.inf):
            with pytest.raises(ValueError, match=field):
                SafetyLimits(**{**dataclasses.asdict(LIMITS), field: bad})


# ------------------------------------------------------------------------------ input range


def test_input_range_boundaries_with_margin():
    check = InputRangeCheck([0.0, -2.0], [10.0, 2.0])
    lo0, hi0 = -INPUT_RANGE_MARGIN * 10.0, 10.0 + INPUT_RANGE_MARGIN * 10.0   # -1, 11
    lo1, hi1 = -2.0 - INPUT_RANGE_MARGIN * 4.0, 2.0 + INPUT_RANGE_MARGIN * 4.0  # -2.4, 2.4
    assert check.inside([lo0, lo1]) and check.inside([hi0, hi1]) and check.inside([5.0, 0.0])
    assert not check.inside([lo0 - EPS, 0.0])
    assert not check.inside([hi0 + EPS, 0.0])
    assert not check.inside([0.0, lo1 - EPS])
    assert not check.inside([0.0, hi1 + EPS])
    assert not check.inside([math.nan, 0.0]) and not check.inside([0.0, math.inf])


def test_input_range_of_a_constant_training_feature_is_the_value_itself():
    check = InputRangeCheck([3.0], [3.0])
    assert check.inside([3.0])
    assert not check.inside([3.0 + EPS]) and not check.inside([3.0 - EPS])


# ------------------------------------------------------------------------------ prediction


def test_prediction_plausibility_boundary():
    assert check_prediction(0.0) is None
    assert check_prediction(MAX_PLAUSIBLE_E_HAT_RAD) is None
    assert check_prediction(-MAX_PLAUSIBLE_E_HAT_RAD) is None
    assert check_prediction(MAX_PLAUSIBLE_E_HAT_RAD + EPS) == "implausible"
    assert check_prediction(-MAX_PLAUSIBLE_E_HAT_RAD - EPS) == "implausible"
    for bad in (math.nan, math.inf, -math.inf):
        assert check_prediction(bad) == "non_finite"


# ------------------------------------------------------------------------------ residual


def drive_residual(mon: ResidualMonitor, errors_now, e_hat: float, u1: float = 0.0, t0: float = 0.0):
    """Cycles at T: observe the realised error, then record a constant prediction."""
    for k, e in enumerate(errors_now):
        now = t0 + k * T
        mon.observe(e, now)
        mon.record(e_hat, u1, now)


def test_residual_perfect_model_stays_low():
    mon = ResidualMonitor(T, 0.2)
    assert mon.delay_cycles == 4
    drive_residual(mon, [0.1] * 40, e_hat=0.1)
    assert mon.rms == pytest.approx(0.0) and not mon.high


def test_residual_compares_with_the_prediction_made_tau_ago():
    # predictions ramp 0, 0.01, 0.02, ...; the realised error at cycle k equals the prediction made at
    # k-4 (τ = 0.2 s): a perfect model, although prediction and error now differ by 0.04
    mon = ResidualMonitor(T, 0.2)
    for k in range(40):
        now = k * T
        mon.observe(0.01 * (k - 4), now)
        mon.record(0.01 * k, 0.0, now)
    assert mon.rms == pytest.approx(0.0, abs=1e-12) and not mon.high


def test_residual_accounts_for_the_applied_correction():
    # the correction u1 = 0.05 sent τ ago has reached θ: the error expected now is ê − u1
    mon = ResidualMonitor(T, 0.2)
    drive_residual(mon, [0.05] * 30, e_hat=0.1, u1=0.05)
    assert mon.rms == pytest.approx(0.0, abs=1e-12)


def test_residual_absolute_limit_boundary_and_min_samples():
    # ê = −0.1 while the error is small: the residual r = e − ê is 3× the error, so only the absolute
    # limit decides. r at the limit (float-wise) is not high, just past it is.
    limit = RESIDUAL_RMS_LIMIT_RAD
    at = ResidualMonitor(T, 0.2)
    drive_residual(at, [limit - 0.1 - EPS] * 40, e_hat=-0.1)
    assert at.rms == pytest.approx(limit) and at.target_rms == pytest.approx(limit - 0.1)
    assert not at.high
    past = ResidualMonitor(T, 0.2)
    drive_residual(past, [limit - 0.1 + 1e-6] * 40, e_hat=-0.1)
    assert past.high
    # the first 4 cycles have nothing to compare with; then MIN_SAMPLES residuals are needed
    few = ResidualMonitor(T, 0.2)
    drive_residual(few, [1.0] * (4 + RESIDUAL_MIN_SAMPLES - 1), e_hat=-1.0)
    assert not few.high
    few.observe(1.0, (4 + RESIDUAL_MIN_SAMPLES - 1) * T)
    assert few.high


def test_residual_relative_limit_boundary():
    # a large error (1 rad) missed completely (ê = 0): the residual equals the error: not high,
    # the correction is still no worse than none; a residual just larger than the error is high
    assert RESIDUAL_RELATIVE_LIMIT == 1.0
    equal = ResidualMonitor(T, 0.2)
    drive_residual(equal, [1.0] * 40, e_hat=0.0)
    assert equal.rms == pytest.approx(equal.target_rms) and not equal.high
    worse = ResidualMonitor(T, 0.2)
    drive_residual(worse, [1.0] * 40, e_hat=-1e-6)
    assert worse.high
    # a 0.3 rad miss of a 1 rad error (large in absolute terms) is tolerated
    good_enough = ResidualMonitor(T, 0.2)
    drive_residual(good_enough, [1.0] * 40, e_hat=0.7)
    assert good_enough.rms == pytest.approx(0.3) and not good_enough.high


def test_residual_target_includes_the_applied_correction():
    # compensating: ê = 0.4, u1 = 0.2, the angle did not move: e stays 0.2. Expected error now
    # ê − u1 = 0.2 (r = 0); the error without compensation would have been e + u1 = 0.4.
    mon = ResidualMonitor(T, 0.2)
    drive_residual(mon, [0.2] * 30, e_hat=0.4, u1=0.2)
    assert mon.rms == pytest.approx(0.0, abs=1e-12) and mon.target_rms == pytest.approx(0.4)


def test_residual_hysteresis_and_recovery():
    mon = ResidualMonitor(T, 0.2)
    drive_residual(mon, [0.3] * 30, e_hat=-0.3)          # r = 0.6, y = 0.3: high
    assert mon.high
    # r = 0.12 now: below the absolute limit 0.15 but above 0.7·0.15 = 0.105, and y = 0.02 makes the
    # relative ratio 6: stays high (hysteresis)
    drive_residual(mon, [0.02] * 40, e_hat=-0.1, t0=30 * T)
    assert mon.rms == pytest.approx(0.12) and mon.high
    # r = 0.10 < 0.105: recovered
    drive_residual(mon, [0.02] * 40, e_hat=-0.08, t0=70 * T)
    assert mon.rms == pytest.approx(0.10) and not mon.high


def test_residual_recovers_when_the_model_explains_the_error_again():
    mon = ResidualMonitor(T, 0.2)
    drive_residual(mon, [0.3] * 30, e_hat=-0.3)
    assert mon.high
    # a large manoeuvre well predicted: r = 0.3 (above the absolute limit) but y = 1.0: 0.3 < 0.7·1.0
    drive_residual(mon, [1.0] * 40, e_hat=0.7, t0=30 * T)
    assert not mon.high


def test_residual_ignores_predictions_not_made_tau_ago():
    # cycles 2T apart and τ = 3T: no prediction was made within T/2 of t − τ
    mon = ResidualMonitor(T, 0.15)
    for k in range(30):
        now = k * 2 * T
        mon.observe(1.0, now)
        mon.record(0.0, 0.0, now)
    assert math.isnan(mon.rms) and not mon.high


def test_residual_finds_the_prediction_made_tau_ago_in_true_time():
    # Changed with the rate-independent core: predictions are kept by grid time, not by a count of
    # calls. Cycles 2T apart (a planner slower than the model) with τ = 4T: the prediction made
    # exactly τ ago exists and is used (the old count-based monitor never judged here).
    mon = ResidualMonitor(T, 0.2)
    for k in range(30):
        now = k * 2 * T
        mon.observe(1.0, now)
        mon.record(-0.5, 0.0, now)
    assert mon.rms == pytest.approx(1.5) and mon.high


def test_residual_skips_cycles_without_prediction_and_resets():
    mon = ResidualMonitor(T, 0.2)
    for k in range(30):
        mon.observe(1.0, k * T)
        mon.record(math.nan, 0.0, k * T)
    assert math.isnan(mon.rms)
    drive_residual(mon, [0.5] * 30, e_hat=-0.5, t0=30 * T)
    assert mon.high
    mon.reset()
    assert not mon.high and math.isnan(mon.rms)


# ------------------------------------------------------------------------------ output: size


def test_size_limit_boundary():
    lim = limiter(loose(max_correction_rad=0.2), jerk=1e9)
    assert step_at_t(lim, 0.0, 0.2, 10.0) == (0.2, 0.2, None)
    lim.reset()
    u, u1, reason = step_at_t(lim, 0.0, 0.2 + EPS, 10.0)
    assert (u, u1, reason) == (0.2, 0.2, None) and lim.counters["limited_size"] == 1
    lim.reset()
    assert step_at_t(lim, 0.0, -0.2 - EPS, 10.0) == (-0.2, -0.2, None)


# ------------------------------------------------------------------------------ output: rate


@pytest.mark.parametrize("speed", SPEEDS)
def test_rate_limit_boundary_across_speeds(speed):
    rate = 400 * DEG
    lim = limiter(loose(max_correction_rate_rad_s=rate))
    u2 = 0.1
    # expected step: configured rate, tightened by the lateral jerk the correction may add
    magnitude = 100.0  # loose cap and lateral limit: allowed |u| = cap
    delta = min(magnitude / RATIO, 0.49 * math.pi)
    jerk_rate = MAX_CORRECTION_LAT_JERK_M_S3 * L * RATIO * math.cos(delta) ** 2 / v_eff(speed) ** 2
    step = T * min(rate, jerk_rate)
    assert T * lim.bounds(u2, speed)[1] == pytest.approx(step, rel=1e-12)
    u, u1, reason = step_at_t(lim, u2, step, speed)                    # exactly one step: passes
    assert reason is None and u1 == step and lim.counters["limited_rate"] == 0
    u, u1, reason = step_at_t(lim, u2, 2 * step + EPS, speed)          # one unit past the next step
    assert reason is None and u1 == pytest.approx(2 * step, abs=1e-15)
    assert lim.counters["limited_rate"] == 1
    u, u1, reason = step_at_t(lim, u2, -1.0, speed)                    # downwards too
    assert u1 == pytest.approx(step, abs=1e-15) and u == pytest.approx(u2 + step, abs=1e-15)


def test_rate_limit_is_the_configured_rate_at_low_speed_and_jerk_bound_at_high_speed():
    lim = limiter(LIMITS)
    assert lim.bounds(0.0, 0.0)[1] == pytest.approx(LIMITS.max_correction_rate_rad_s)
    # at 30 m/s: 5·2.85·14.8/31² = 0.2195 rad/s, × cos² of the road angle at the lateral limit
    # (|u| ≤ 14.8·atan(5·2.85/31²) = 0.2195 rad of steering wheel)
    cos2 = math.cos(lat_angle_limit(5.0, 30.0) / RATIO) ** 2
    assert lim.bounds(0.0, 30.0)[1] == pytest.approx(5.0 * L * RATIO / 31.0 ** 2 * cos2, rel=1e-12)


def test_correction_ramps_in_after_passthrough():
    lim = limiter(loose(max_correction_rate_rad_s=1.0), jerk=1e9)   # 0.05 rad per cycle
    got = [step_at_t(lim, 0.0, 0.12, 5.0)[1] for _ in range(4)]
    assert got == pytest.approx([0.05, 0.10, 0.12, 0.12])
    lim.reset()
    assert step_at_t(lim, 0.0, 0.12, 5.0)[1] == pytest.approx(0.05)


# ------------------------------------------------------------------------------ output: lateral accel


@pytest.mark.parametrize("speed", SPEEDS)
def test_lateral_accel_boundary_across_speeds(speed):
    a_max = 3.0
    lim = limiter(loose(max_lateral_accel_m_s2=a_max), jerk=1e9)
    bound = lat_angle_limit(a_max, speed)
    assert lim.bounds(0.0, speed)[0] == pytest.approx(bound, rel=1e-12)
    u2 = 0.5 * bound
    u, u1, reason = step_at_t(lim, u2, bound - u2, speed)               # exactly at the limit
    assert reason is None and u == pytest.approx(bound, rel=1e-12)
    assert lim.counters["limited_output"] == 0
    lim.reset()
    u, u1, reason = step_at_t(lim, u2, bound - u2 + 1e-6, speed)        # just past: cut back to the limit
    assert reason is None and u == pytest.approx(bound, rel=1e-12)
    assert lim.counters["limited_output"] == 1
    assert abs(lat_accel(u, speed)) <= a_max * (1 + 1e-9)
    lim.reset()
    u, u1, reason = step_at_t(lim, -u2, -(bound - u2) - 1e-6, speed)    # and to the right
    assert u == pytest.approx(-bound, rel=1e-12)


@pytest.mark.parametrize("speed", SPEEDS[1:])
def test_planner_beyond_lateral_limit_correction_may_only_pull_back(speed):
    a_max = 3.0
    lim = limiter(loose(max_lateral_accel_m_s2=a_max), jerk=1e9)
    u2 = 1.5 * lat_angle_limit(a_max, speed)
    # pushing further: dropped, pass-through with reason safety, same_bits(u, u2) itself (to the bit)
    u, u1, reason = step_at_t(lim, u2, 0.01, speed)
    assert reason == "safety" and same_bits(u, u2) and u1 == 0.0
    assert lim.u1_prev == 0.0
    # pulling back towards the limit: allowed
    u, u1, reason = step_at_t(lim, u2, -0.01, speed)
    assert reason is None and u == pytest.approx(u2 - 0.01)


def test_command_cap_boundary():
    cap = 8.0
    lim = limiter(loose(max_command_rad=cap), jerk=1e9)
    assert step_at_t(lim, 7.9, 0.1, 5.0)[0] == pytest.approx(8.0)
    lim.reset()
    u, u1, reason = step_at_t(lim, 7.9, 0.1 + 1e-6, 5.0)
    assert u == cap and u1 == pytest.approx(0.1) and lim.counters["limited_output"] == 1
    lim.reset()
    u, u1, reason = step_at_t(lim, cap, 0.05, 5.0)            # the planner already at the cap
    assert reason == "safety" and u == cap
    u, u1, reason = step_at_t(lim, 9.0, -0.05, 5.0)           # beyond the cap: only back towards it
    assert reason is None and u == pytest.approx(8.95)


@pytest.mark.parametrize("u2,u1,speed", [(math.nan, 0.0, 5.0), (0.0, math.nan, 5.0), (0.0, math.inf, 5.0),
                                         (0.0, 0.1, math.nan)])
def test_non_finite_inputs_drop_the_correction(u2, u1, speed):
    lim = limiter()
    u, applied, reason = step_at_t(lim, u2, u1, speed)
    assert reason == "safety" and applied == 0.0
    assert same_bits(u, u2)


def test_reverse_speed_uses_magnitude():
    lim = limiter(loose(max_lateral_accel_m_s2=3.0), jerk=1e9)
    assert lim.bounds(0.0, -10.0) == lim.bounds(0.0, 10.0)


# ------------------------------------------------------------------------------ properties


finite_angle = st.floats(-12.0, 12.0, allow_nan=False)
correction = st.one_of(st.floats(-5.0, 5.0, allow_nan=False), st.just(0.0))
speed_st = st.floats(-5.0, 60.0, allow_nan=False)


@settings(max_examples=400, deadline=None)
@given(steps=st.lists(st.tuples(finite_angle, correction, speed_st), min_size=1, max_size=30))
def test_property_output_invariants(steps):
    lim = limiter(LIMITS)
    for u2, u1_req, speed in steps:
        prev = lim.u1_prev
        limited_before = lim.counters["limited_output"]
        u, u1, reason = step_at_t(lim, u2, u1_req, speed)
        assert math.isfinite(u)
        assert abs(u - u2) <= LIMITS.max_correction_rad + 1e-12
        assert abs(u) <= max(LIMITS.max_command_rad, abs(u2)) + 1e-12
        assert abs(lat_accel(u, speed)) <= max(LIMITS.max_lateral_accel_m_s2, abs(lat_accel(u2, speed))) \
            * (1 + 1e-9) + 1e-9
        if reason is not None:
            assert reason == "safety" and same_bits(u, u2) and u1 == 0.0 and lim.u1_prev == 0.0
        else:
            assert u == pytest.approx(u2 + u1, abs=1e-12)
            magnitude = max(min(LIMITS.max_command_rad, lat_angle_limit(5.0, speed)), abs(u2))
            step = T * rate_limit(magnitude, speed, LIMITS)
            assert lim.bounds(u2, speed) == pytest.approx((magnitude, step / T), rel=1e-12)
            if lim.counters["limited_output"] == limited_before:
                assert abs(u1 - prev) <= step + 1e-12
            else:   # the output check only ever shrinks the size- and rate-limited correction towards 0
                sized = max(-LIMITS.max_correction_rad, min(LIMITS.max_correction_rad, u1_req))
                rated = max(prev - step, min(prev + step, sized))
                assert u1 * rated > 0 and abs(u1) <= abs(rated) + 1e-12


@settings(max_examples=200, deadline=None)
@given(u2=finite_angle, u1=correction, speed=speed_st)
def test_property_zero_correction_is_exact_passthrough(u2, u1, speed):
    lim = limiter(LIMITS)
    u, applied, reason = step_at_t(lim, u2, 0.0, speed)
    assert u == u2 and applied == 0.0


# ------------------------------------------------------------------------------ the gate


def test_gate_without_model_has_no_validity_checks():
    gate = SafetyGate(LIMITS, period_s=T, wheelbase_m=L, steer_ratio=RATIO)
    assert gate.inputs is None and gate.residual is None
    assert not gate.features_inside([0.0])


def test_gate_with_model_uses_metadata_ranges_and_tau():
    meta = make_metadata(features=("command_in", "speed"), taps=4, tau_s=0.15,
                         input_min=(-1.0, 0.0), input_max=(1.0, 20.0))
    gate = SafetyGate(LIMITS, period_s=T, wheelbase_m=L, steer_ratio=RATIO, metadata=meta)
    assert gate.residual.delay_cycles == 3
    assert gate.features_inside([1.2, 22.0]) and not gate.features_inside([1.2 + 1e-6, 10.0])
    assert gate.check_prediction(math.nan) == "non_finite"
    step_at_t(gate, 0.0, 0.05, 5.0)
    assert gate.output.u1_prev != 0.0
    gate.passthrough()
    assert gate.output.u1_prev == 0.0


def test_gate_reset_forgets_the_residual_and_the_last_correction():
    meta = make_metadata(features=("command_in",), taps=1, input_min=(-1.0,), input_max=(1.0,))
    gate = SafetyGate(LIMITS, period_s=T, wheelbase_m=L, steer_ratio=RATIO, metadata=meta)
    drive_residual(gate.residual, [0.5] * 30, e_hat=-0.5)
    step_at_t(gate, 0.0, 0.05, 5.0)
    assert gate.residual.high and gate.output.u1_prev != 0.0
    gate.reset()
    assert not gate.residual.high and gate.output.u1_prev == 0.0


def test_bad_construction_of_the_parts():
    with pytest.raises(ValueError):
        InputRangeCheck([0.0, 1.0], [1.0])
    for kwargs in (dict(period_s=0.0, wheelbase_m=L, steer_ratio=RATIO),
                   dict(period_s=T, wheelbase_m=0.0, steer_ratio=RATIO),
                   dict(period_s=T, wheelbase_m=L, steer_ratio=0.0)):
        with pytest.raises(ValueError):
            OutputLimiter(LIMITS, **kwargs)


def test_limiter_counters_through_the_core_api():
    lim = limiter(loose(max_correction_rad=0.1), jerk=1e9)
    step_at_t(lim, 0.0, 0.5, 5.0)
    assert lim.counters == {"limited_size": 1, "limited_rate": 0, "limited_output": 0}


def test_exact_negative_bounds_are_not_limits():
    # at −bound exactly nothing is limited (and no counter moves), for size, rate and output
    lim = limiter(loose(max_correction_rad=0.2), jerk=1e9)
    assert step_at_t(lim, 0.0, -0.2, 10.0) == (-0.2, -0.2, None)
    assert lim.counters["limited_size"] == 0
    rate = limiter(loose(max_correction_rate_rad_s=1.0), jerk=1e9)     # 0.05 rad per cycle
    assert step_at_t(rate, 0.0, -0.05, 5.0) == (-0.05, -0.05, None)
    assert rate.counters["limited_rate"] == 0
    cap = limiter(loose(max_command_rad=8.0), jerk=1e9)
    u, u1, reason = step_at_t(cap, -7.9, -0.1, 5.0)
    assert reason is None and u == pytest.approx(-8.0) and u >= -8.0
    assert cap.counters["limited_output"] == 0


def test_residual_exact_boundaries():
    # binary-exact numbers so that "at the limit" is exactly at it
    at = ResidualMonitor(T, 0.2, limit_rad=0.25)
    drive_residual(at, [0.0] * 30, e_hat=-0.25)                 # r = 0.25 exactly, y = 0
    assert at.rms == 0.25 and not at.high
    # recovery needs the RMS strictly below recover_fraction × the absolute limit ...
    mon = ResidualMonitor(T, 0.2, limit_rad=0.25, recover_fraction=0.5)
    drive_residual(mon, [0.0] * 30, e_hat=-0.5)
    assert mon.high
    drive_residual(mon, [0.0] * 30, e_hat=-0.125, t0=30 * T)   # r = 0.125 = 0.5 × 0.25
    assert mon.rms == 0.125 and mon.high
    # ... or strictly below recover_fraction × the relative limit
    rel = ResidualMonitor(T, 0.2, limit_rad=0.0625, recover_fraction=0.5)
    drive_residual(rel, [0.5] * 30, e_hat=-0.5)                # r = 1.0 > y = 0.5: high
    assert rel.high
    drive_residual(rel, [0.5] * 30, e_hat=0.25, t0=30 * T)     # r = 0.25 = 0.5 × y
    assert rel.rms == 0.25 and rel.target_rms == 0.5 and rel.high


def test_residual_uses_the_prediction_nearest_t_minus_tau_within_half_a_period():
    # Changed with the rate-independent core (true-time slots): the prediction looked up is the one
    # whose grid slot is nearest t − τ, accepted only within T/2 of it. T = 0.5 s, τ = 1 s (exact binary times).
    mon = ResidualMonitor(0.5, 1.0)
    assert mon.delay_cycles == 2
    mon.record(0.1, 0.0, 0.0)
    mon.record(0.2, 0.0, 0.5)
    mon.observe(0.3, 1.125)                 # t − τ = 0.125: the prediction made at 0.0
    assert mon.rms == pytest.approx(0.2)
    mon.observe(0.3, 1.375)                 # t − τ = 0.375: the one made at 0.5
    assert mon.rms == pytest.approx(math.sqrt((0.2 ** 2 + 0.1 ** 2) / 2))
    lone = ResidualMonitor(0.5, 1.0)
    lone.record(0.1, 0.0, 0.0)
    lone.observe(0.3, 1.2499999)            # 0.2499999 after the only prediction: within T/2
    assert lone.rms == pytest.approx(0.2)
    late = ResidualMonitor(0.5, 1.0)
    late.record(0.1, 0.0, 0.0)
    late.observe(0.3, 1.2500001)            # nearest slot is the next one, which holds nothing
    assert math.isnan(late.rms)


# ------------------------------------------------------------------------------ rate per second


def test_rate_limit_is_per_second_for_a_burst_of_commands_1ms_apart():
    # The adversarial test: commands 1 ms apart took u1 0 → 5° in 10.5 ms against 40 °/s. Per second
    # of real time, the correction may move 40 °/s × (time since the last command) and no more.
    rate = 40 * DEG
    lim = limiter(loose(max_correction_rate_rad_s=rate), jerk=1e9)
    lim.reset(0.0)                           # a pass-through command at t = 0 (u1 = 0 then)
    times = [0.001 * (k + 1) for k in range(11)]
    got = [lim.apply(0.0, 5 * DEG, 5.0, t)[1] for t in times]
    for t, u1 in zip(times, got, strict=True):
        assert u1 == pytest.approx(rate * t, rel=1e-9)
    assert got[-1] < 0.5 * DEG               # 0.44° after 11 ms, not 5°
    assert lim.counters["limited_rate"] == 11


def test_rate_step_is_rate_times_elapsed_capped_at_one_period():
    lim = limiter(loose(max_correction_rate_rad_s=1.0), jerk=1e9)      # 1 rad/s
    lim.reset(0.0)
    assert lim.apply(0.0, 1.0, 5.0, 0.02)[1] == pytest.approx(0.02)   # 20 ms: 0.02 rad
    assert lim.apply(0.0, 1.0, 5.0, 1.02)[1] == pytest.approx(0.07)   # a 1 s gap earns one T: +0.05
    assert lim.apply(0.0, 1.0, 5.0, 1.02)[1] == pytest.approx(0.07)   # the same time again: no step
    assert lim.apply(0.0, 1.0, 5.0, 1.00)[1] == pytest.approx(0.07)   # time going back: no step
    assert lim.apply(0.0, 1.0, 5.0, 1.01)[1] == pytest.approx(0.08)   # 10 ms after the last command


def test_first_command_after_construction_gets_one_period():
    lim = limiter(loose(max_correction_rate_rad_s=1.0), jerk=1e9)
    assert lim.apply(0.0, 1.0, 5.0, 123.0)[1] == pytest.approx(0.05)


@settings(max_examples=300, deadline=None)
@given(steps=st.lists(st.tuples(st.floats(0.0, 0.2), correction, st.floats(0.0, 40.0)), min_size=2, max_size=40))
def test_property_rate_per_second_at_any_command_timing(steps):
    # |Δu1| between two consecutive commands ≤ rate × min(Δt, T), whatever their timing (the output
    # check may only cut it back further towards 0)
    lim = limiter(LIMITS)
    now = 0.0
    lim.reset(now)
    prev = 0.0
    for dt, u1_req, speed in steps:
        now += dt
        limited_before = lim.counters["limited_output"]
        _, u1, _ = lim.apply(0.1, u1_req, speed, now)
        if lim.counters["limited_output"] == limited_before:
            assert abs(u1 - prev) <= LIMITS.max_correction_rate_rad_s * min(dt, T) + 1e-12
        else:
            assert abs(u1) <= abs(prev) + LIMITS.max_correction_rate_rad_s * min(dt, T) + 1e-12
        prev = u1
