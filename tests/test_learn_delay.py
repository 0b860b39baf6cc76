"""Delay analysis (Fig. 7, Fig. 6 split, cross-correlation) on signals whose delay we set."""

from __future__ import annotations

import numpy as np
import pytest

from dbw_gateway.errors import UserError
from dbw_gateway.learn.delay import (
    default_shifts,
    shift_rmse_curve,
    straight_curve_rmse,
    xcorr_delay,
)

PERIOD = 0.02


def _smooth_command(n: int, seed: int = 0) -> np.ndarray:
    """Band-limited random steering command (rad), a sum of slow sines."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * PERIOD
    u = np.zeros(n)
    for _ in range(6):
        u += rng.uniform(0.05, 0.4) * np.sin(2 * np.pi * rng.uniform(0.05, 0.6) * t + rng.uniform(0, 6.3))
    return u


def _delayed(u: np.ndarray, delay_samples: int) -> np.ndarray:
    return np.concatenate([np.full(delay_samples, u[0]), u[:-delay_samples]])


def test_default_shifts_is_the_paper_grid():
    shifts = default_shifts()
    assert shifts[0] == 0.0 and shifts[1] == pytest.approx(0.02) and shifts[-1] == pytest.approx(0.40)
    assert len(shifts) == 21


def test_shift_curve_recovers_a_pure_delay_exactly():
    u = _smooth_command(3000)
    theta = _delayed(u, 10)  # 0.2 s
    t = np.arange(u.size) * PERIOD
    curve = shift_rmse_curve(t, u, theta)
    assert curve.tau_s == pytest.approx(0.20)
    assert curve.rmse_at_tau == pytest.approx(0.0, abs=1e-12)
    assert curve.share_explained == pytest.approx(1.0)
    assert curve.rmse_unshifted > 0.05


def test_shift_curve_share_matches_a_known_disturbance_split():
    """θ = u(t − τ) + noise: RMSE(τ) is the noise RMS, so the share is 1 − noise/RMSE(0)."""
    rng = np.random.default_rng(3)
    u = _smooth_command(5000, seed=1)
    noise = rng.normal(0.0, 0.03, u.size)
    theta = _delayed(u, 8) + noise  # 0.16 s
    t = np.arange(u.size) * PERIOD
    curve = shift_rmse_curve(t, u, theta)
    assert curve.tau_s == pytest.approx(0.16)
    window = t - 0.40 >= t[0]
    noise_rms = np.sqrt(np.mean(noise[window] ** 2))
    rmse0 = np.sqrt(np.mean((theta[window] - u[window]) ** 2))
    assert curve.rmse_unshifted == pytest.approx(rmse0)
    assert curve.share_explained == pytest.approx(1 - noise_rms / rmse0, abs=0.01)


def test_shift_curve_linear_hold_finds_shifts_between_samples():
    """Data at T = 0.05 s, delay 0.08 s: with linear interpolation the 0.02 s grid finds 0.08 s."""
    t = np.arange(2000) * 0.05
    u = np.sin(0.7 * t) + 0.3 * np.sin(2.1 * t)
    theta = np.sin(0.7 * (t - 0.08)) + 0.3 * np.sin(2.1 * (t - 0.08))
    assert shift_rmse_curve(t, u, theta, hold="linear").tau_s == pytest.approx(0.08)


def test_shift_curve_previous_hold_matches_an_ecu_holding_the_command():
    """Commands every 0.05 s, held by the ECU, measured every 0.01 s 0.20 s later: exact with 'previous'."""
    t = np.arange(5000) * 0.01
    frame_times = np.floor(t / 0.05 + 1e-9) * 0.05
    u_held = np.sin(0.9 * frame_times) + 0.4 * np.sin(2.3 * frame_times)
    theta = np.sin(0.9 * (np.floor((t - 0.2) / 0.05 + 1e-9) * 0.05)) \
        + 0.4 * np.sin(2.3 * (np.floor((t - 0.2) / 0.05 + 1e-9) * 0.05))
    curve = shift_rmse_curve(t, u_held, theta)
    assert curve.tau_s == pytest.approx(0.20)
    assert curve.rmse_at_tau == pytest.approx(0.0, abs=1e-9)


def test_straight_curve_split_by_hand():
    command = np.array([0.1, 0.0, 0.5, -0.6])
    measured = np.array([0.0, 0.1, 0.3, -0.2])  # |θ| < 0.2 → first two samples straight
    split = straight_curve_rmse(command, measured)
    assert split.n_straight == 2 and split.n_curve == 2
    assert split.rmse_straight == pytest.approx(0.1)
    assert split.rmse_curve == pytest.approx(np.sqrt((0.2 ** 2 + 0.4 ** 2) / 2))
    assert split.rmse_all == pytest.approx(np.sqrt((0.01 + 0.01 + 0.04 + 0.16) / 4))


def test_xcorr_recovers_delay_with_high_confidence():
    u = _smooth_command(4000, seed=2)
    theta = _delayed(u, 11) + np.random.default_rng(0).normal(0, 0.005, u.size)
    est = xcorr_delay(u, theta, PERIOD)
    assert est.tau_samples == 11
    assert est.tau_s == pytest.approx(0.22, abs=PERIOD / 2)
    assert est.confidence > 0.99 and est.trusted


def test_xcorr_on_unrelated_signals_is_not_trusted():
    rng = np.random.default_rng(5)
    est = xcorr_delay(rng.normal(size=2000), rng.normal(size=2000), PERIOD)
    assert not est.trusted


@pytest.mark.parametrize("bad", [
    dict(t_s=[0.0, 0.1, 0.1, 0.2], command=[0, 0, 0, 0], measured=[0, 0, 0, 0]),
    dict(t_s=[0.0, 0.1, 0.2], command=[0, 0], measured=[0, 0, 0]),
    dict(t_s=[0.0, 0.1, 0.2], command=[0, np.nan, 0], measured=[0, 0, 0]),
    dict(t_s=[0.0, 0.1, 0.2], command=[0, 0, 0], measured=[0, 0, 0]),  # shorter than 0.4 s
])
def test_bad_input_is_a_user_error(bad):
    with pytest.raises(UserError):
        shift_rmse_curve(**bad)
