"""Build real ONNX MLP graphs with known weights and dbw_gateway metadata, inside the test.

Why: the gateway must be tested against real onnxruntime sessions, and a test model must have a known
origin (no binary file of unknown provenance). These graphs are the same shape as the paper's TDNN
(dense → tanh → dense → tanh → dense), built node by node with the `onnx` package, so the expected
output can be computed with numpy from the same weights (`mlp_reference`).

Reused by other engineers' tests: `write_mlp_model(path, ...)`, `linear_model(...)`,
`make_metadata(...)`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from dbw_gateway.model_meta import METADATA_KEY, ModelMetadata

OPSET = 17
IR_VERSION = 8   # readable by every onnxruntime >= 1.14


def make_metadata(features: Sequence[str] = ("command_in", "measured_angle", "speed"), taps: int = 8,
                  period_s: float = 0.05, tau_s: float = 0.2,
                  input_min: Sequence[float] | None = None, input_max: Sequence[float] | None = None,
                  network: str = "tdnn", input_name: str = "x", output_name: str = "e_hat") -> ModelMetadata:
    """Metadata with wide default ranges (±10 per feature) unless given."""
    n = len(features)
    return ModelMetadata(
        network=network, features=tuple(features), taps=taps, period_s=period_s, tau_s=tau_s,
        input_min=tuple(input_min) if input_min is not None else (-10.0,) * n,
        input_max=tuple(input_max) if input_max is not None else (10.0,) * n,
        input_name=input_name, output_name=output_name,
        training_data_sha256="0" * 64, created_utc="2026-01-01T00:00:00Z",
        versions={"builder": "tests/onnx_models.py"})


def random_mlp_weights(n_inputs: int, hidden: Sequence[int] = (8, 6), seed: int = 0,
                       scale: float = 0.3) -> list[tuple[np.ndarray, np.ndarray]]:
    """Deterministic (W, b) per layer; the last layer maps to one output."""
    rng = np.random.default_rng(seed)
    sizes = [n_inputs, *hidden, 1]
    return [(rng.normal(0.0, scale, (a, b)).astype(np.float32), rng.normal(0.0, scale, b).astype(np.float32))
            for a, b in zip(sizes[:-1], sizes[1:], strict=True)]


def mlp_reference(weights: list[tuple[np.ndarray, np.ndarray]], x: np.ndarray) -> np.ndarray:
    """numpy forward pass of the same graph (tanh on every hidden layer, linear output)."""
    h = np.asarray(x, dtype=np.float32)
    for i, (w, b) in enumerate(weights):
        h = h @ w + b
        if i < len(weights) - 1:
            h = np.tanh(h)
    return h


def build_mlp_model(weights: list[tuple[np.ndarray, np.ndarray]], metadata: ModelMetadata | None,
                    input_width: int | None = None, extra_metadata: dict[str, str] | None = None) -> onnx.ModelProto:
    """ONNX graph x[N, width] → e_hat[N, 1]; `metadata=None` leaves the dbw_gateway key out."""
    in_name = metadata.input_name if metadata else "x"
    out_name = metadata.output_name if metadata else "e_hat"
    width = input_width if input_width is not None else weights[0][0].shape[0]
    nodes, inits = [], []
    prev = in_name
    for i, (w, b) in enumerate(weights):
        inits += [numpy_helper.from_array(w, f"W{i}"), numpy_helper.from_array(b, f"B{i}")]
        last = i == len(weights) - 1
        gemm_out = out_name if last else f"h{i}"
        nodes.append(helper.make_node("MatMul", [prev, f"W{i}"], [f"m{i}"]))
        nodes.append(helper.make_node("Add", [f"m{i}", f"B{i}"], [gemm_out if last else f"a{i}"]))
        if not last:
            nodes.append(helper.make_node("Tanh", [f"a{i}"], [gemm_out]))
        prev = gemm_out
    graph = helper.make_graph(
        nodes, "dbw_gateway_test_mlp",
        [helper.make_tensor_value_info(in_name, TensorProto.FLOAT, ["N", width])],
        [helper.make_tensor_value_info(out_name, TensorProto.FLOAT, ["N", 1])],
        initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="dbw-gateway-tests")
    model.ir_version = IR_VERSION
    props = dict(extra_metadata or {})
    if metadata is not None:
        props[METADATA_KEY] = metadata.to_json()
    helper.set_model_props(model, props)
    onnx.checker.check_model(model)
    return model


def write_mlp_model(path: str | Path, metadata: ModelMetadata | None = None,
                    hidden: Sequence[int] = (8, 6), seed: int = 0, scale: float = 0.3,
                    input_width: int | None = None) -> tuple[Path, list[tuple[np.ndarray, np.ndarray]]]:
    """Write an (8, 6) tanh MLP with deterministic weights; returns (path, weights)."""
    metadata = metadata if metadata is not None else make_metadata()
    weights = random_mlp_weights(input_width or metadata.input_width, hidden, seed, scale)
    model = build_mlp_model(weights, metadata, input_width)
    path = Path(path)
    onnx.save(model, str(path))
    return path, weights


def linear_model(path: str | Path, metadata: ModelMetadata, coefficients: Sequence[float],
                 bias: float = 0.0) -> Path:
    """A graph e_hat = x·c + bias (one MatMul + Add): exact, hand-checkable predictions.

    Useful where a test needs to choose ê: e.g. coefficient 1 on the newest `error_in` tap makes
    ê(t+τ) equal the current error.
    """
    c = np.asarray(coefficients, dtype=np.float32).reshape(-1, 1)
    if c.shape[0] != metadata.input_width:
        raise ValueError(f"need {metadata.input_width} coefficients, got {c.shape[0]}")
    model = build_mlp_model([(c, np.asarray([bias], dtype=np.float32))], metadata)
    path = Path(path)
    onnx.save(model, str(path))
    return path
