"""The gain schedule: ramps on speed and |dv/dt|, and the dv/dt estimate from the speed signal."""

from __future__ import annotations

import math

import pytest

from dbw_gateway.schedule import ACCELERATION_WINDOW_S, AccelerationEstimate, GainSchedule


def ramp(x: float, low: float, high: float) -> float:
    """The reference ramp: 0 at or below `low`, 1 at or above `high`, linear between, NaN → 0."""
    if not x > low:
        return 0.0
    return 1.0 if x >= high else (x - low) / (high - low)


def two_ramps(schedule: GainSchedule, speed: float, accel: float) -> float:
    """The schedule written the slow, obvious way (speed ramp(s), then the |dv/dt| ramp)."""
    f = 1.0
    if schedule.speed_m_s is not None:
        p = schedule.speed_m_s
        f = ramp(speed, p[0], p[1])
        if len(p) == 4:
            f = min(f, 1.0 - ramp(speed, p[2], p[3]))
    if schedule.accel_m_s2 is not None:
        q = schedule.accel_m_s2
        f = min(f, 0.0 if math.isnan(accel) else 1.0 - ramp(abs(accel), q[0], q[1]))
    return f


@pytest.mark.parametrize(("x", "value"), [(0.0, 0.0), (1.0, 0.0), (1.5, 0.5), (2.0, 1.0), (9.0, 1.0),
                                          (math.nan, 0.0)])
def test_ramp(x, value):
    assert GainSchedule(speed_m_s=(1.0, 2.0)).factor(x, 0.0) == pytest.approx(value)


def test_acceleration_is_the_slope_of_the_speed_over_the_window():
    est = AccelerationEstimate(window_s=0.2)
    values = [est.update(0.05 * k, 10.0 - 2.0 * 0.05 * k) for k in range(8)]
    # half a window (0.1 s) of history is needed: samples 0 and 1 span only 0 and 0.05 s
    assert math.isnan(values[0]) and math.isnan(values[1])
    assert values[2:] == pytest.approx([-2.0] * 6)
    assert est.value == pytest.approx(-2.0)


def test_acceleration_forgets_what_is_older_than_the_window():
    est = AccelerationEstimate(window_s=0.2)
    for k in range(10):                       # 0 … 0.45 s at 10 m/s, then a step to 11 m/s
        est.update(0.05 * k, 10.0)
    assert est.value == pytest.approx(0.0)
    est.update(0.5, 11.0)                     # oldest kept sample is at 0.3 s: slope 1 m/s over 0.2 s
    assert est.value == pytest.approx(5.0)
    for k in range(11, 16):
        est.update(0.05 * k, 11.0)
    assert est.value == pytest.approx(0.0)


def test_a_non_finite_speed_or_a_reset_restarts_the_estimate():
    est = AccelerationEstimate()
    for k in range(5):
        est.update(0.05 * k, 5.0 + 0.05 * k)
    assert est.value == pytest.approx(1.0)
    assert math.isnan(est.update(0.25, math.nan))
    assert math.isnan(est.update(0.30, 5.0))
    est.update(0.35, 5.0)
    est.update(0.40, 5.0)
    assert est.value == pytest.approx(0.0)
    est.reset()
    assert math.isnan(est.value)


def test_window_default_and_validation():
    assert AccelerationEstimate().window_s == ACCELERATION_WINDOW_S
    with pytest.raises(ValueError):
        AccelerationEstimate(window_s=0.0)


@pytest.mark.parametrize(("accel", "factor"), [(0.0, 1.0), (1.0, 1.0), (1.5, 0.5), (-1.5, 0.5), (2.0, 0.0),
                                               (-6.0, 0.0), (math.nan, 0.0)])
def test_accel_band_fades_out_with_the_size_of_dv_dt(accel, factor):
    schedule = GainSchedule(accel_m_s2=(1.0, 2.0))
    assert schedule.active
    assert schedule.factor(10.0, accel) == pytest.approx(factor)


def test_the_schedule_is_the_smaller_of_the_speed_and_accel_factors():
    schedule = GainSchedule(speed_m_s=(4.0, 8.0), accel_m_s2=(1.0, 2.0))
    assert schedule.factor(6.0, 0.0) == pytest.approx(0.5)       # speed says 0.5
    assert schedule.factor(10.0, 1.75) == pytest.approx(0.25)    # accel says 0.25
    assert schedule.factor(6.0, 1.75) == pytest.approx(0.25)
    assert not GainSchedule().active
    assert GainSchedule().factor(0.0, math.nan) == 1.0           # no schedule: full gain


@pytest.mark.parametrize("band", [(2.0, 1.0), (1.0, 1.0), (-1.0, 1.0), (1.0, 2.0, 3.0), (1.0, math.inf)])
def test_accel_band_must_be_two_increasing_values(band):
    with pytest.raises(ValueError, match="gain_schedule_accel_m_s2"):
        GainSchedule(accel_m_s2=band)


def test_the_one_pass_factor_equals_the_two_ramps():
    schedule = GainSchedule(speed_m_s=(4.0, 8.0, 12.0, 14.0), accel_m_s2=(0.5, 1.5))
    for speed in (-1.0, 0.0, 4.0, 5.0, 8.0, 10.0, 12.0, 13.0, 14.0, 20.0, math.nan):
        for accel in (-3.0, -1.5, -1.0, -0.5, 0.0, 0.25, 0.5, 1.0, 1.49, 1.5, 4.0, math.nan):
            expected = two_ramps(schedule, speed, accel)
            assert schedule.factor(speed, accel) == pytest.approx(expected, abs=1e-12), (speed, accel)
    two = GainSchedule(speed_m_s=(4.0, 8.0))
    assert [two.factor(v, math.nan) for v in (3.0, 6.0, 9.0)] == pytest.approx([0.0, 0.5, 1.0])
