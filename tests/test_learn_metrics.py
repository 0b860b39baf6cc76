"""CC (eq. 6) and CE (eq. 7) against values worked out by hand."""

from __future__ import annotations

import math

import pytest

from dbw_gateway.learn.metrics import coefficient_of_efficiency, correlation_coefficient, evaluate


def test_cc_by_hand():
    # measured 1,2,3 (mean 2, deviations -1,0,1); predicted 1,3,2 (mean 2, deviations -1,1,0)
    # numerator = 1 + 0 + 0 = 1; each root-sum-square = sqrt(2) -> CC = 1/2
    assert correlation_coefficient([1, 2, 3], [1, 3, 2]) == pytest.approx(0.5)


def test_cc_is_invariant_to_scale_and_offset_but_ce_is_not():
    measured = [0.1, -0.2, 0.4, 0.0]
    predicted = [2 * v + 1 for v in measured]
    assert correlation_coefficient(measured, predicted) == pytest.approx(1.0)
    assert coefficient_of_efficiency(measured, predicted) < 0


def test_ce_by_hand():
    # measured 1,2,3: spread = 2; predicted 1,2,4: SSE = 1 -> CE = 1 - 1/2 = 0.5
    assert coefficient_of_efficiency([1, 2, 3], [1, 2, 4]) == pytest.approx(0.5)
    # predicting the mean gives CE = 0; perfect gives 1
    assert coefficient_of_efficiency([1, 2, 3], [2, 2, 2]) == pytest.approx(0.0)
    assert coefficient_of_efficiency([1, 2, 3], [1, 2, 3]) == pytest.approx(1.0)


def test_anticorrelated_and_degenerate_cases():
    assert correlation_coefficient([1, 2, 3], [3, 2, 1]) == pytest.approx(-1.0)
    assert math.isnan(correlation_coefficient([1, 2, 3], [5, 5, 5]))
    assert math.isnan(coefficient_of_efficiency([4, 4, 4], [1, 2, 3]))
    with pytest.raises(ValueError):
        correlation_coefficient([1, 2], [1, 2, 3])


def test_evaluate_row():
    row = evaluate([1, 2, 3], [1, 2, 4])
    assert row["ce"] == pytest.approx(0.5)
    assert row["rmse"] == pytest.approx(math.sqrt(1 / 3))
    assert row["n"] == 3
