"""The fused ensemble graph: five nodes, equal to the scikit-learn ensemble, same metadata contract.

The shipped model and a member-by-member file (models/baselines/bp.onnx, written by the earlier
exporter) are both checked: the fused re-export of the old file gives the old file's outputs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest

from dbw_gateway.learn.export import export_ensemble, export_linear, onnx_predict, read_metadata, refuse_file
from dbw_gateway.learn.fused import MlpStack
from dbw_gateway.learn.networks import fit_mlp_ensemble
from dbw_gateway.model_meta import ModelMetadata
from dbw_gateway.predictor import load_predictor

REPO = Path(__file__).resolve().parents[1]
SHIPPED = REPO / "models" / "tdnn_default.onnx"
LEGACY_BP = REPO / "models" / "baselines" / "bp.onnx"
FUSED_OPS = ["Gemm", "Tanh", "Gemm", "Tanh", "Gemm"]


def _metadata(features: tuple[str, ...], taps: int, network: str = "tdnn") -> ModelMetadata:
    n = len(features)
    return ModelMetadata(network=network, features=features, taps=taps, period_s=0.05, tau_s=0.2,
                         input_min=(-10.0,) * n, input_max=(10.0,) * n)


@pytest.fixture(scope="module")
def ensemble_data():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(600, 12)) * np.array([1.0, 0.5, 3.0] * 4) + np.array([0.0, 0.1, 8.0] * 4)
    y = np.tanh(x[:, 0] - 0.5 * x[:, 3]) * 0.3 + 0.01 * x[:, 2] + rng.normal(scale=0.01, size=600)
    return x, y, fit_mlp_ensemble(x[:400], y[:400], starts=3, max_iter=60, seed=0)


def test_fused_export_is_five_nodes_and_equals_the_sklearn_ensemble(ensemble_data, tmp_path):
    x, _, ensemble = ensemble_data
    path = export_ensemble(ensemble, _metadata(("command_in", "measured_angle", "speed"), 4), tmp_path / "m.onnx")
    assert [n.op_type for n in onnx.load(str(path)).graph.node] == FUSED_OPS
    held_out = x[400:]
    np.testing.assert_allclose(onnx_predict(path, held_out), ensemble.predict(held_out), atol=1e-6, rtol=0)
    # the numpy reference of the stacked weights is the same ensemble (member by member)
    np.testing.assert_allclose(MlpStack.from_ensemble(ensemble).predict(held_out), ensemble.predict(held_out),
                               atol=1e-12, rtol=0)
    predictor, metadata = load_predictor(path)     # the gateway's own loader and check
    assert metadata.taps == 4
    assert predictor.predict(held_out[0].astype(np.float32)) == pytest.approx(
        float(ensemble.predict(held_out[:1])[0]), abs=1e-6)


def test_fused_algebra_matches_members_for_deeper_networks():
    rng = np.random.default_rng(0)
    sizes = (5, 4, 3, 2, 1)
    layers = tuple(tuple((rng.normal(size=(a, b)), rng.normal(size=b)) for a, b in zip(sizes[:-1], sizes[1:], strict=True))
                   for _ in range(3))
    stack = MlpStack(rng.normal(size=5), rng.uniform(0.5, 2, size=5), 0.3, 1.7, layers)
    x = rng.normal(size=(50, 5))
    h = x
    fused = stack.fused()
    for j, (w, b) in enumerate(fused):
        h = h @ w + b
        if j < len(fused) - 1:
            h = np.tanh(h)
    np.testing.assert_allclose(h.ravel(), stack.predict(x), atol=1e-12)
    assert fused[1][0].shape == (12, 9)          # block-diagonal: 3 members × (4 → 3)
    assert np.count_nonzero(fused[1][0]) == 3 * 4 * 3


def test_member_by_member_file_refuses_to_the_same_outputs_and_metadata(tmp_path):
    target = refuse_file(LEGACY_BP, tmp_path / "bp_fused.onnx")
    legacy_nodes = len(onnx.load(str(LEGACY_BP)).graph.node)
    assert legacy_nodes > 50 and [n.op_type for n in onnx.load(str(target)).graph.node] == FUSED_OPS
    assert read_metadata(str(target)) == read_metadata(str(LEGACY_BP))
    metadata = read_metadata(str(LEGACY_BP))
    rng = np.random.default_rng(1)
    low, high = np.array(metadata.input_min), np.array(metadata.input_max)
    x = np.tile(low + rng.uniform(size=(300, low.size)) * (high - low), (1, metadata.taps))
    np.testing.assert_allclose(onnx_predict(target, x), onnx_predict(LEGACY_BP, x), atol=1e-6, rtol=0)


def test_shipped_model_is_fused_and_loads():
    model = onnx.load(str(SHIPPED))
    assert [n.op_type for n in model.graph.node] == FUSED_OPS
    predictor, metadata = load_predictor(SHIPPED)
    assert metadata.network == "tdnn" and metadata.taps == 8 and metadata.input_width == 32
    assert np.isfinite(predictor.predict(np.zeros(32, np.float32)))


def test_linear_export_equals_numpy(tmp_path):
    rng = np.random.default_rng(2)
    weights, bias = rng.normal(size=8), 0.25
    path = export_linear(weights, bias, _metadata(("command_in", "measured_angle"), 4, "linear"),
                         tmp_path / "lin.onnx")
    x = rng.normal(size=(40, 8))
    np.testing.assert_allclose(onnx_predict(path, x), x @ weights + bias, atol=1e-6, rtol=0)
    assert load_predictor(path)[1].network == "linear"
