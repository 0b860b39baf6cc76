"""Online estimates (gateway/online.py): the delay estimator on synthetic data, the fit monitor's CC and
CE by hand, the verdict, the state round trip."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dbw_gateway.online import (
    DELAY_MIN_NCC,
    DelayEstimate,
    DelayEstimator,
    FitMonitor,
    OnlineMonitor,
    OnlineSettings,
    fit_scores,
    masked_ncc,
    parabolic_peak,
)

T = 0.05


def steer(t: np.ndarray | float) -> np.ndarray | float:
    """A planner's steering: three incommensurate sines, 0.13–0.71 Hz, up to 0.6 rad of wheel."""
    return 0.3 * np.sin(2 * np.pi * 0.13 * t) + 0.2 * np.sin(2 * np.pi * 0.37 * t + 1.0) \
        + 0.1 * np.sin(2 * np.pi * 0.71 * t + 2.0)


def feed(est: DelayEstimator, delay_s: float, seconds: float = 120.0, speed: float = 10.0,
         noise_rad: float = 0.002, command=steer, seed: int = 1) -> DelayEstimate:
    rng = np.random.default_rng(seed)
    for k in range(round(seconds / T)):
        t = k * T
        est.add(t, float(command(t)), float(command(t - delay_s)) + rng.normal(0.0, noise_rad), speed)
    return est.compute(est.snapshot())


@pytest.mark.parametrize("delay_s", [0.08, 0.17, 0.20, 0.23, 0.31, 0.46])
def test_delay_estimator_recovers_a_known_delay_within_one_10_ms_step(delay_s):
    # θ(t) = u(t − d) + 0.1° noise, d not a multiple of T: the parabola refines between grid samples
    estimate = feed(DelayEstimator(T), delay_s)
    assert estimate.accepted and estimate.confidence >= DELAY_MIN_NCC
    assert abs(estimate.delay_s - delay_s) < 0.010


def test_no_excitation_means_low_confidence_and_no_estimate():
    # a command that does not move (a straight road): nothing is excited, nothing accepted
    estimate = feed(DelayEstimator(T), 0.2, command=lambda t: 0.05)
    assert estimate.excited_s == 0.0 and estimate.confidence == 0.0
    assert not estimate.accepted and math.isnan(estimate.delay_s)


def test_standstill_is_not_excitation():
    estimate = feed(DelayEstimator(T), 0.2, speed=1.0)
    assert estimate.excited_s == 0.0 and not estimate.accepted


def test_too_little_excited_data_gives_no_estimate():
    estimate = feed(DelayEstimator(T), 0.2, seconds=20.0)       # < 25 s of excited samples
    assert not estimate.accepted and math.isnan(estimate.delay_s)


def test_an_uncorrelated_angle_is_not_accepted():
    # the command moves but θ does not follow it: the peak correlation is far below 0.95
    est = DelayEstimator(T)
    rng = np.random.default_rng(3)
    for k in range(2400):
        est.add(k * T, float(steer(k * T)), float(rng.normal(0.0, 0.3)), 10.0)
    estimate = est.compute(est.snapshot())
    assert not estimate.accepted and estimate.confidence < 0.5 and math.isnan(estimate.delay_s)


def test_the_estimate_is_the_median_of_the_accepted_windows():
    est = DelayEstimator(T)
    for d in (0.23, 0.26, 0.23):
        est.reset()
        feed(est, d)
    assert abs(est.estimate.delay_s - 0.23) < 0.002        # one window's flip to 0.26 is outvoted


def test_a_rejected_window_keeps_the_last_accepted_delay():
    est = DelayEstimator(T)
    first = feed(est, 0.23)
    est.reset()
    again = feed(est, 0.2, command=lambda t: 0.05)
    assert first.accepted and not again.accepted and again.delay_s == first.delay_s


def test_a_delay_beyond_the_search_range_is_not_accepted():
    est = DelayEstimator(T, max_delay_s=0.3)
    estimate = feed(est, 0.45)
    assert not estimate.accepted


def test_missed_grid_cycles_do_not_shift_the_estimate():
    # every 7th grid sample missing: pairs are matched by time, not by index
    est = DelayEstimator(T)
    for k in range(2400):
        if k % 7 == 3:
            continue
        t = k * T
        est.add(t, float(steer(t)), float(steer(t - 0.23)), 10.0)
    estimate = est.compute(est.snapshot())
    assert estimate.accepted and abs(estimate.delay_s - 0.23) < 0.010


def test_masked_ncc_and_parabolic_peak_by_hand():
    u = np.array([0.0, 1.0, 0.0, -1.0, 0.0, 1.0, 0.0, -1.0])
    theta = np.roll(u, 1)                                          # θ(i) = u(i − 1)
    ncc = masked_ncc(u, theta, np.ones(8, bool), np.array([0.0, 1.0, 2.0, 0.5]))
    assert ncc[1] == pytest.approx(1.0) and ncc[0] == pytest.approx(0.0, abs=1e-12)
    # lag 2: θ(i + 2) = u(i + 1) over i = 0 … 5: a = (0, 1, 0, −1, 0, 1), b = (1, 0, −1, 0, 1, 0);
    # means 1/6 each, Σab = 0 → cov = 0 − 6/36 = −1/6; Σa² − 6·(1/6)² = 17/6 = the same for b → −1/17
    assert ncc[2] == pytest.approx(-1.0 / 17.0)
    # half a sample: θ interpolated halfway between θ(i) and θ(i + 1), i.e. (u(i − 1) + u(i))/2 ...
    half = 0.5 * (theta[:-1] + theta[1:])
    a, b = u[:7] - u[:7].mean(), half - half.mean()
    assert ncc[3] == pytest.approx(float(a @ b / math.sqrt((a @ a) * (b @ b))))
    # parabola through (0, 0.5), (1, 1.0), (2, 0.7): vertex at 1 + 0.5·(0.5 − 0.7)/(0.5 − 2 + 0.7)
    assert parabolic_peak(np.array([0.5, 1.0, 0.7]), 1) == pytest.approx(1.0 + 0.5 * (-0.2) / (-0.8))
    assert parabolic_peak(np.array([1.0, 0.5]), 0) == 0.0         # at the edge: not refined


def test_fit_scores_by_hand():
    # p = [0, 1, 2, 3], y = [0, 1, 2, 5]: deviations p [-1.5, -0.5, 0.5, 1.5], y [-2, -1, 0, 3]
    # Σpp = 5, Σyy = 14, Σpy = 3 + 0.5 + 0 + 4.5 = 8 → CC = 8/√70; CE = 1 − Σ(p − y)²/Σyy = 1 − 4/14
    cc, ce = fit_scores(np.array([0.0, 1.0, 2.0, 3.0]), np.array([0.0, 1.0, 2.0, 5.0]))
    assert cc == pytest.approx(8.0 / math.sqrt(70.0)) and ce == pytest.approx(1.0 - 4.0 / 14.0)
    perfect = fit_scores(np.array([1.0, 2.0, 4.0]), np.array([1.0, 2.0, 4.0]))
    assert perfect == pytest.approx((1.0, 1.0))
    # the mean as prediction has CE 0; a prediction of the wrong sign has CC −1 and CE < 0
    assert fit_scores(np.full(3, 2.0), np.array([1.0, 2.0, 3.0]))[1] == pytest.approx(0.0)
    cc, ce = fit_scores(np.array([-1.0, 0.0, 1.0]), np.array([1.0, 0.0, -1.0]))
    assert cc == pytest.approx(-1.0) and ce == pytest.approx(1.0 - 8.0 / 2.0)


def test_fit_monitor_judges_only_with_enough_data_and_a_moving_error():
    fit = FitMonitor(T)
    for k in range(round(29.0 / T)):                               # 29 s < 30 s
        y = 0.1 * math.sin(0.2 * k)
        fit.add(0.9 * y, y)
    assert math.isnan(fit.compute(fit.snapshot()).ce)
    for k in range(round(29.0 / T), round(60.0 / T)):
        y = 0.1 * math.sin(0.2 * k)
        fit.add(0.9 * y, y)
    est = fit.compute(fit.snapshot())
    assert est.ce == pytest.approx(1.0 - 0.01, abs=1e-3) and est.cc == pytest.approx(1.0)
    still = FitMonitor(T)
    for _ in range(round(60.0 / T)):
        still.add(0.001, 0.002)                                    # a straight road: no variance
    assert math.isnan(still.compute(still.snapshot()).ce)
    fit.add(math.nan, 0.1)                                          # pairs without ê are skipped
    assert len(fit.snapshot()) == round(60.0 / T)


def test_fit_window_keeps_only_the_last_minutes():
    fit = FitMonitor(T, window_s=60.0)
    for k in range(round(100.0 / T)):
        fit.add(0.0, 0.1 * math.sin(0.2 * k))
    assert len(fit.snapshot()) == round(60.0 / T)


def test_verdict_delay_mismatch_and_fit_low():
    mon = OnlineMonitor(T, 0.2, OnlineSettings(delay_tolerance_s=0.05, min_ce=0.5))
    assert mon.verdict() == ""
    mon.delay.estimate = DelayEstimate(0.25, 0.99, 30.0, True)      # exactly at the tolerance
    assert mon.verdict() == ""
    mon.delay.estimate = DelayEstimate(0.26, 0.99, 30.0, True)
    assert mon.verdict() == "delay_mismatch"
    mon.delay.estimate = DelayEstimate(0.21, 0.99, 30.0, True)
    mon.fit.estimate = mon.fit.estimate.__class__(0.6, 0.49, 60.0, 0.1)
    assert mon.verdict() == "fit_low"
    no_model = OnlineMonitor(T, None)
    no_model.delay.estimate = DelayEstimate(0.9, 0.99, 30.0, True)
    assert no_model.verdict() == ""


def test_monitor_refreshes_on_grid_time_and_reports_a_mismatch_end_to_end():
    # a plant with 0.4 s of delay under a model trained for 0.2 s: after enough excited data the
    # monitor says delay_mismatch (refreshed on the grid's own time, as the lockstep loop does)
    mon = OnlineMonitor(T, 0.2)
    for k in range(round(60.0 / T)):
        t = k * T
        mon.tick(t, float(steer(t)), float(steer(t - 0.4)), 10.0, math.nan, math.nan)
        if mon.refresh_due():
            mon.refresh(mon.snapshot())
    assert mon.refreshes == 12 and mon.reason == "delay_mismatch"        # every 5 s of grid time
    assert mon.status()["delay_s"] == pytest.approx(0.4, abs=0.01)


def test_status_is_json_and_state_round_trips():
    mon = OnlineMonitor(T, 0.2)
    for k in range(round(40.0 / T)):
        t = k * T
        y = 0.1 * math.sin(0.3 * k)
        mon.tick(t, float(steer(t)), float(steer(t - 0.21)), 10.0, 0.95 * y, y)
    mon.refresh(mon.snapshot())
    status = mon.status()
    json.dumps(status, allow_nan=False)
    assert status["delay_s"] == pytest.approx(0.21, abs=0.01) and status["ce"] > 0.9
    assert status["reason"] == "" and status["model_tau_s"] == 0.2
    restored = OnlineMonitor(T, 0.2)
    restored.from_state(json.loads(json.dumps(mon.to_state())))
    assert restored.delay.estimate.delay_s == mon.delay.estimate.delay_s
    assert restored.fit.estimate.ce == mon.fit.estimate.ce
    restored.from_state({"delay_s": "nonsense", "ce": True})        # a damaged section: unknowns
    assert math.isnan(restored.delay.estimate.delay_s) and math.isnan(restored.fit.estimate.ce)


def test_the_age_of_the_sampled_report_is_not_counted_as_delay():
    # reports every 50 ms, sampled by commands: the sampled angle is 0 … 40 ms old (mean 20 ms); the
    # delay to the angle's own report time is what the model's τ means
    est = DelayEstimator(T)
    for k in range(2400):
        t = k * T
        age = 0.01 * (k % 5)                               # 0, 10, 20, 30, 40 ms
        est.add(t, float(steer(t)), float(steer(t - age - 0.2)), 10.0, measured_age_s=age)
    estimate = est.compute(est.snapshot())
    assert estimate.accepted and abs(estimate.delay_s - 0.2) < 0.010


def test_queued_samples_give_the_same_windows_whenever_they_are_written():
    """tick() only queues (the control path); the window written at every snapshot, once at the end,
    or by the bound when nobody snapshots, is the same to the bit, a fit reset included."""
    rng = np.random.default_rng(4)
    rows = [(k * T, float(rng.normal(0.0, 0.2)), float(rng.normal(0.0, 0.2)), float(rng.uniform(0.0, 12.0)),
             float(rng.normal(0.0, 0.1)) if k % 7 else math.nan, float(rng.normal(0.0, 0.1)),
             float(rng.uniform(0.0, 0.01))) for k in range(3000)]
    eager, lazy = OnlineMonitor(T, 0.2), OnlineMonitor(T, 0.2)
    for k, row in enumerate(rows):
        eager.tick(*row)
        lazy.tick(*row)
        eager.snapshot()
        if k == 1700:
            eager.fit.reset()
            lazy.fit.reset()
        assert len(lazy.delay._pending) < 5 * lazy.delay._ring.size and len(lazy.fit._pending) < 2 * lazy.fit._ring.size
    for a, b in zip(eager.snapshot(), lazy.snapshot(), strict=True):
        assert a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
