"""Table I's PCA: eigenvalues and contribution rates on data whose covariance is known exactly."""

from __future__ import annotations

import numpy as np
import pytest

from dbw_gateway.errors import UserError
from dbw_gateway.learn.pca import PAPER_SELECTED, PAPER_TABLE_I, contribution_rates, markdown_table


def _exact_covariance_data(variances, n=400, seed=0, mixing=None):
    """n samples whose sample covariance is exactly diag(variances) (then optionally rotated)."""
    rng = np.random.default_rng(seed)
    raw = rng.normal(size=(n, len(variances)))
    raw -= raw.mean(axis=0)
    q, _ = np.linalg.qr(raw)             # orthonormal, zero-mean columns
    data = q * np.sqrt((n - 1) * np.asarray(variances, dtype=float))
    return data if mixing is None else data @ mixing.T


def test_unscaled_eigenvalues_and_rates_are_the_variances():
    features = ["speed", "measured_angle", "torque"]
    result = contribution_rates(_exact_covariance_data([4.0, 9.0, 1.0]), features, standardised=False)
    np.testing.assert_allclose(result.eigenvalues, [9.0, 4.0, 1.0])
    np.testing.assert_allclose(result.contribution, [9 / 14, 4 / 14, 1 / 14])
    assert result.dominant == ("measured_angle", "speed", "torque")


def test_standardised_removes_units():
    features = ["a", "b", "c"]
    result = contribution_rates(_exact_covariance_data([4.0, 900.0, 0.01]), features, standardised=True)
    np.testing.assert_allclose(result.eigenvalues, [1.0, 1.0, 1.0], atol=1e-9)


def test_correlated_features_share_one_component():
    # b = a exactly, c independent: standardised eigenvalues are 2, 1, 0
    base = _exact_covariance_data([1.0, 1.0])
    data = np.column_stack([base[:, 0], base[:, 0], base[:, 1]])
    result = contribution_rates(data, ["a", "b", "c"], standardised=True)
    np.testing.assert_allclose(result.eigenvalues, [2.0, 1.0, 0.0], atol=1e-9)
    assert result.dominant[1] == "c"


def test_selection_rule_gives_the_papers_three_features_on_the_papers_numbers():
    names = ["measured_angle", "speed", "torque", "turning_radius_inv", "accel", "vel_yz", "gyro",
             "wheel_fr", "wheel_fl", "wheel_rr", "wheel_rl"]
    variances = [value for _, value, _ in PAPER_TABLE_I]
    result = contribution_rates(_exact_covariance_data(variances, n=200), names, standardised=False)
    np.testing.assert_allclose(result.contribution[:3], [0.4780, 0.4739, 0.0475], atol=5e-4)
    assert set(result.selected) == set(PAPER_SELECTED)
    assert "Steering wheel angle" in markdown_table(result, result)


def test_bad_input():
    with pytest.raises(UserError):
        contribution_rates(np.ones((3, 3)), ["a", "b", "c"], standardised=False)   # too few samples
    with pytest.raises(UserError):
        contribution_rates(np.column_stack([np.arange(10.0), np.ones(10)]), ["a", "b"], standardised=True)
