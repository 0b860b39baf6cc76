"""Closed-loop metrics against hand-computed trajectories."""

from __future__ import annotations

import numpy as np
import pytest

from dbw_gateway.evaluate import metrics


def test_rms_and_rate():
    assert metrics.rms(np.array([3.0, -4.0])) == pytest.approx(np.sqrt(12.5))
    t = np.array([0.0, 0.5, 1.0])
    np.testing.assert_allclose(metrics.rate(t, np.array([0.0, 1.0, 0.0])), [2.0, -2.0])


def test_rate_reversals_hand_computed():
    # rates (dt = 1 s): +0.5, +0.6, 0.0, -0.4, +0.05 (inside band), +0.3, -0.2 with threshold 0.25
    t = np.arange(8, dtype=float)
    rates = [0.5, 0.6, 0.0, -0.4, 0.05, 0.3, -0.2]
    angle = np.concatenate([[0.0], np.cumsum(rates)])
    # excursions: +0.6, -0.4, +0.3 (the -0.2 stays inside the band) -> 2 reversals,
    # swings |−0.4−0.6| = 1.0 and |0.3+0.4| = 0.7 -> mean 0.85
    count, amp = metrics.rate_reversals(t, angle, threshold_rad_s=0.25)
    assert count == 2
    assert amp == pytest.approx(0.85)


def test_no_reversal_for_monotone_steering():
    t = np.linspace(0, 1, 11)
    assert metrics.rate_reversals(t, t ** 2, threshold_rad_s=0.1) == (0, 0.0)


def test_jerk_cost_hand_computed():
    t = np.array([0.0, 0.1, 0.2])
    a = np.array([0.0, 0.1, 0.3])  # jerks 1 and 2 m/s^3 -> mean(1, 4) * 100 = 250
    assert metrics.lateral_jerk_cost(t, a) == pytest.approx(250.0)


def test_improvement_pct():
    assert metrics.improvement_pct(2.0, 1.0) == pytest.approx(50.0)
    assert metrics.improvement_pct(1.0, 1.2) == pytest.approx(-20.0)
    assert metrics.improvement_pct(0.0, 1.0) == 0.0


def test_mode_time():
    t = np.array([0.0, 0.05, 0.10, 0.15])
    out = metrics.mode_time(t, ["PI", "PI", "PD", "passthrough"])
    assert out == pytest.approx({"PI": 0.10, "PD": 0.05, "passthrough": 0.05})


def test_low_pass_keeps_a_slow_swing_and_removes_jitter():
    t = np.arange(0, 10, 0.01)
    slow = np.sin(2 * np.pi * 0.3 * t)
    jitter = 0.05 * np.sin(2 * np.pi * 20 * t)
    filtered = metrics.low_pass(t, slow + jitter)
    inner = slice(100, -100)                       # away from the filter's edge transients
    assert np.max(np.abs(filtered[inner] - slow[inner])) < 0.01
    # the jitter's rate (0.05·2π·20 ≈ 6.3 /s amplitude) is gone from the rate
    assert metrics.rms(metrics.rate(t, filtered)[inner]) == pytest.approx(
        metrics.rms(metrics.rate(t, slow)[inner]), rel=0.02)
