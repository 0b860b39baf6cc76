"""The safety gate beyond tests/test_safety.py's limits: the remaining branches (100 % line and
branch coverage) and the behaviour that mutation testing (make safety) found no test pinned down."""

from __future__ import annotations

import math

import pytest

from dbw_gateway import safety
from tests.onnx_models import make_metadata

LIMITS = safety.SafetyLimits(max_correction_rad=1.0, max_correction_rate_rad_s=7.0, max_command_rad=8.0,
                      max_lateral_accel_m_s2=5.0, staleness_s=0.1)
T = 0.05


def limiter(**kw) -> safety.OutputLimiter:
    return safety.OutputLimiter(LIMITS, period_s=T, wheelbase_m=kw.get("wheelbase_m", 2.85),
                         steer_ratio=kw.get("steer_ratio", 14.8))


def test_construction_errors_say_exactly_what_is_wrong() -> None:
    with pytest.raises(ValueError, match="^input_min and input_max differ in length$"):
        safety.InputRangeCheck([0.0], [1.0, 2.0])
    for kw in ({"wheelbase_m": 0.0}, {"steer_ratio": 0.0}):
        with pytest.raises(ValueError, match="^wheelbase_m, steer_ratio and period_s must be > 0$"):
            limiter(**kw)
    limiter(wheelbase_m=0.5, steer_ratio=0.5)     # small but positive: a model car is fine


def test_a_record_at_a_non_finite_time_is_ignored() -> None:
    monitor = safety.ResidualMonitor(T, 0.2)
    monitor.record(0.1, 0.0, math.nan)
    monitor.record(0.1, 0.0, math.inf)
    assert monitor._anchor != monitor._anchor    # still NaN: no record set the grid's phase
    monitor.record(0.1, 0.0, 1.0)
    assert monitor._anchor == 1.0


def test_a_fresh_monitor_has_judged_nothing() -> None:
    monitor = safety.ResidualMonitor(T, 0.2)
    assert monitor.high is False and math.isnan(monitor.rms) and math.isnan(monitor.target_rms)
    assert safety.ResidualMonitor(T, 0.0).delay_cycles == 0 and safety.ResidualMonitor(T, 0.2).delay_cycles == 4


def _feed(monitor: safety.ResidualMonitor, start: float, n: int, e_hat: float, error: float, u1: float = 0.0) -> None:
    for k in range(n):
        now = start + k * T
        monitor.observe(error, now)
        monitor.record(e_hat, u1, now)


def test_residuals_are_exact_at_any_clock_offset() -> None:
    """The prediction made τ ago is found on the grid anchored at the first record, wherever the
    clock starts; residual and target RMS are then exact (predicted 0.1, realised 0.3, u1 0.05)."""
    for start in (0.0, 1000.0):
        for n in (15, 30):               # before and after the window first wraps (20 samples)
            monitor = safety.ResidualMonitor(T, 0.2)
            _feed(monitor, start, n, e_hat=0.1, error=0.3, u1=0.05)
            assert monitor.rms == pytest.approx(0.3 - (0.1 - 0.05))
            assert monitor.target_rms == pytest.approx(0.3 + 0.05)


def test_a_prediction_is_compared_only_within_half_a_period_of_then() -> None:
    """Commands off the grid: a record 0.074 s after the anchor sits in grid slot 1; a realised
    error whose `then` falls in that slot but 48 ms from it (more than T/2) is not compared with it."""
    monitor = safety.ResidualMonitor(T, 0.2)
    monitor.record(0.1, 0.0, 10.0)
    monitor.record(0.1, 0.0, 10.074)
    monitor.observe(0.3, 10.026 + 0.2)
    assert monitor._n == 0
    monitor.observe(0.3, 10.06 + 0.2)          # 14 ms from it: compared
    assert monitor._n == 1
    # exactly half a period away (binary-exact times, T = 1/16 s) still counts as that grid point
    monitor = safety.ResidualMonitor(0.0625, 0.25)
    monitor.record(0.1, 0.0, 8.0)
    monitor.record(0.1, 0.0, 8.0625)
    monitor.observe(0.3, 8.03125 + 0.25)
    assert monitor._n == 1


def test_a_gate_passes_its_settings_to_its_parts() -> None:
    meta = make_metadata(features=("command_in", "speed"), taps=2, input_min=(-1.0, 0.0), input_max=(1.0, 40.0))
    gate = safety.SafetyGate(LIMITS, period_s=T, wheelbase_m=2.85, steer_ratio=14.8, metadata=meta,
                      max_e_hat_rad=0.5, residual_limit_rad=0.07)
    assert gate.residual is not None and gate.residual.tau_s == meta.tau_s and gate.residual.limit_rad == 0.07
    assert gate.check_prediction(0.4) is None and gate.check_prediction(0.6) == "implausible"
    default = safety.SafetyGate(LIMITS, period_s=T, wheelbase_m=2.85, steer_ratio=14.8, metadata=None)
    assert default.check_prediction(safety.MAX_PLAUSIBLE_E_HAT_RAD * 0.99) is None
    assert default.limits is LIMITS


def test_a_pass_through_time_is_where_the_next_ramp_starts() -> None:
    gate = safety.SafetyGate(LIMITS, period_s=T, wheelbase_m=2.85, steer_ratio=14.8, metadata=None)
    gate.passthrough(5.0)
    u, u1, reason = gate.apply(0.0, 1.0, 0.0, 5.0 + T / 2)     # half a period after: half a step
    assert reason is None and u1 == pytest.approx(gate.output.bounds(0.0, 0.0)[1] * T / 2)


def test_a_gate_without_a_model_resets_its_limiter_only() -> None:
    gate = safety.SafetyGate(LIMITS, period_s=T, wheelbase_m=2.85, steer_ratio=14.8, metadata=None)
    assert gate.residual is None and gate.inputs is None
    gate.output.u1_prev = 0.5
    gate.reset()
    assert gate.output.u1_prev == 0.0
    assert not gate.features_inside([0.0])


def test_after_a_non_finite_input_the_correction_ramps_in_from_zero() -> None:
    lim = limiter()
    lim.u1_prev, lim.t_prev = 0.5, 0.0
    assert lim.apply(0.0, math.nan, 0.0, T)[2] == "safety"
    u, u1, reason = lim.apply(0.0, 1.0, 0.0, 2 * T)
    assert reason is None and u1 == pytest.approx(lim.bounds(0.0, 0.0)[1] * T)


def test_a_command_at_the_same_time_moves_nothing_and_k_periods_earn_one() -> None:
    lim = limiter()
    lim.apply(0.0, 0.0, 0.0, 1.0)
    assert lim.apply(0.0, 1.0, 0.0, 1.0)[1] == 0.0           # same instant: no step at all
    rate = lim.bounds(0.0, 0.0)[1]
    lim = limiter()
    lim.apply(0.0, 0.0, 0.0, 0.1)
    # 0.15 - 0.1 is 0.04999999999999999 in floats: one period, not a hair less
    assert lim.apply(0.0, 1.0, 0.0, 0.15)[1] == pytest.approx(rate * T, rel=1e-12)
    lim = limiter()
    lim.apply(0.0, 0.0, 0.0, 1.0)
    assert lim.apply(0.0, 1.0, 0.0, 1.0 + T)[1] == pytest.approx(rate * T)   # exactly one period


def test_limiter_counters_count_every_time() -> None:
    lim = limiter()
    for k in range(3):
        lim.apply(0.0, 5.0, 0.0, 1.0 + k * T)
    # 5 rad asked, 1 rad allowed; 7 rad/s × 50 ms = 0.35 rad a step: rate-limited twice, then at the bound
    assert lim.counters["limited_size"] == 3 and lim.counters["limited_rate"] == 2


def test_take_match_hands_over_the_pair_matched_this_cycle_once() -> None:
    """The fit monitor's input: (ê made τ ago, the uncompensated error it predicted), then forgotten."""
    monitor = safety.ResidualMonitor(period_s=0.05, tau_s=0.1)
    assert all(math.isnan(v) for v in monitor.take_match())     # nothing matched yet
    monitor.record(0.3, 0.1, 0.0)          # ê = 0.3 rad made at t = 0 with u1 = 0.1 rad applied
    monitor.record(0.2, 0.0, 0.05)
    monitor.observe(0.25, 0.1)             # the error realised τ = 0.1 s later
    prediction, target = monitor.take_match()
    assert prediction == 0.3
    assert target == pytest.approx(0.25 + safety.ACTUATOR_GAIN * 0.1)   # y = e + the correction sent then
    assert all(math.isnan(v) for v in monitor.take_match())     # handed over once
