"""The model-based lead baseline: hand-computed coefficients, and the ONNX graph the gateway loads."""

from __future__ import annotations

import numpy as np
import pytest

from dbw_gateway.config import validate_model_file
from dbw_gateway.evaluate.lead import lead_coefficients, write_lead_model
from dbw_gateway.predictor import OnnxPredictor


def test_three_tap_coefficients_by_hand():
    # Line through (0, x0), (-T, x1), (-2T, x2), T = 0.05: slope b = 10 (x0 - x2),
    # intercept a = mean + 0.5 (x0 - x2); a + 0.2 b - x0 = (1/3 + 2.5 - 1) x0 + x1/3 + (1/3 - 2.5) x2
    c = lead_coefficients(3, 0.05, 0.2)
    np.testing.assert_allclose(c, [1 / 3 + 1.5, 1 / 3, 1 / 3 - 2.5], atol=1e-12)


@pytest.mark.parametrize("taps", [2, 3, 5])
def test_constant_command_predicts_no_error_and_a_ramp_predicts_tau_times_rate(taps):
    c = lead_coefficients(taps, 0.05, 0.2)
    assert c.sum() == pytest.approx(0.0, abs=1e-12)
    rate = 0.7  # rad/s of steering wheel
    ramp = -np.arange(taps) * 0.05 * rate          # u2(t - kT) for u2 rising at `rate`, u2(t) = 0
    assert c @ ramp == pytest.approx(0.2 * rate)


def test_onnx_lead_model_loads_in_the_gateway_and_matches(tmp_path):
    path = write_lead_model(tmp_path / "lead.onnx", tau_s=0.2, taps=3)
    model = validate_model_file(path, None)
    assert model.metadata.network == "lead"
    assert model.metadata.features == ("command_in",)
    predictor = OnnxPredictor(path, model.metadata)
    x = np.array([0.30, 0.25, 0.20], dtype=np.float32)     # u2 rising 1 rad/s
    assert predictor.predict(x) == pytest.approx(0.2, abs=1e-6)
