"""OnnxPredictor on real onnxruntime sessions of graphs built in the test (tests/onnx_models.py)."""

from __future__ import annotations

import hashlib

import numpy as np
import onnx
import pytest

from dbw_gateway.errors import UserError
from dbw_gateway.predictor import OnnxPredictor, load_predictor
from tests.onnx_models import (
    build_mlp_model,
    linear_model,
    make_metadata,
    mlp_reference,
    random_mlp_weights,
    write_mlp_model,
)


def test_prediction_matches_numpy_forward_pass(tmp_path):
    meta = make_metadata(taps=8)
    path, weights = write_mlp_model(tmp_path / "m.onnx", meta, seed=3)
    pred, read_meta = load_predictor(path)
    assert read_meta == meta
    rng = np.random.default_rng(1)
    for _ in range(20):
        x = rng.normal(0.0, 1.0, meta.input_width).astype(np.float32)
        want = float(mlp_reference(weights, x[None, :])[0, 0])
        assert pred.predict(x) == pytest.approx(want, rel=1e-5, abs=1e-6)


def test_linear_model_is_exact(tmp_path):
    meta = make_metadata(features=("error_in", "speed"), taps=2)
    path = linear_model(tmp_path / "lin.onnx", meta, [1.0, 0.0, 0.5, 0.0], bias=0.25)
    pred, _ = load_predictor(path)
    x = np.array([0.1, 9.0, 0.2, 8.0], dtype=np.float32)
    assert pred.predict(x) == pytest.approx(0.1 + 0.1 + 0.25, abs=1e-6)


def test_model_id_and_sha(tmp_path):
    path, _ = write_mlp_model(tmp_path / "m.onnx", make_metadata(network="narx"))
    pred, _ = load_predictor(path)
    sha = hashlib.sha256(path.read_bytes()).hexdigest()
    assert pred.sha256 == sha
    assert pred.model_id == f"narx-{sha[:12]}"


def test_predict_reuses_its_buffers(tmp_path):
    path, _ = write_mlp_model(tmp_path / "m.onnx")
    pred, meta = load_predictor(path)
    inp, out = pred._input, pred._output
    a = pred.predict(np.ones(meta.input_width, dtype=np.float32))
    b = pred.predict(np.zeros(meta.input_width, dtype=np.float32))
    assert pred._input is inp and pred._output is out
    assert a != b                               # the bound input really is the one the session reads


def test_session_is_single_threaded(tmp_path):
    path, _ = write_mlp_model(tmp_path / "m.onnx")
    pred, _ = load_predictor(path)
    options = pred._session.get_session_options()
    assert options.intra_op_num_threads == 1 and options.inter_op_num_threads == 1


def test_width_mismatch_names_the_file(tmp_path):
    meta = make_metadata(taps=8)                              # wants 24 inputs
    path, _ = write_mlp_model(tmp_path / "wide.onnx", meta, input_width=30)
    with pytest.raises(UserError) as info:
        OnnxPredictor(path, meta)
    msg = str(info.value)
    assert str(path) in msg and "24" in msg and "\n" not in msg


def test_input_name_mismatch(tmp_path):
    meta = make_metadata()
    path, _ = write_mlp_model(tmp_path / "m.onnx", meta)
    other = make_metadata(input_name="features")
    with pytest.raises(UserError, match="inputs"):
        OnnxPredictor(path, other)


def test_output_name_mismatch(tmp_path):
    meta = make_metadata()
    path, _ = write_mlp_model(tmp_path / "m.onnx", meta)
    with pytest.raises(UserError, match="no output 'y'"):
        OnnxPredictor(path, make_metadata(output_name="y"))


def test_missing_and_corrupt_files(tmp_path):
    with pytest.raises(UserError, match="not found"):
        OnnxPredictor(tmp_path / "absent.onnx", make_metadata())
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not an onnx file")
    with pytest.raises(UserError, match="not a loadable ONNX model"):
        OnnxPredictor(bad, make_metadata())


def test_file_without_metadata(tmp_path):
    meta = make_metadata()
    model = build_mlp_model(random_mlp_weights(meta.input_width), None)
    path = tmp_path / "plain.onnx"
    onnx.save(model, str(path))
    with pytest.raises(UserError, match="lacks 'dbw_gateway'"):
        load_predictor(path)


def public_api_prediction(pred: OnnxPredictor, x: np.ndarray) -> float:
    """The same prediction through onnxruntime's public `run` on the predictor's own session."""
    feed = {pred.metadata.input_name: np.asarray(x, dtype=np.float32).reshape(1, -1)}
    (out,) = pred._session.run([pred.metadata.output_name], feed)
    return float(out[0, 0])


def test_fast_path_equals_the_public_onnxruntime_api(tmp_path):
    path, _ = write_mlp_model(tmp_path / "m.onnx", make_metadata(taps=10), seed=7)
    pred, meta = load_predictor(path)
    rng = np.random.default_rng(2)
    for _ in range(10):
        x = rng.normal(0.0, 2.0, meta.input_width).astype(np.float32)
        assert pred.predict(x) == public_api_prediction(pred, x)


def test_double_input_is_refused(tmp_path):
    from onnx import TensorProto, helper

    meta = make_metadata(features=("command_in",), taps=2)
    graph = helper.make_graph(
        [helper.make_node("Cast", ["x"], ["xf"], to=TensorProto.FLOAT),
         helper.make_node("ReduceSum", ["xf"], ["e_hat"], keepdims=1)],
        "double_input",
        [helper.make_tensor_value_info("x", TensorProto.DOUBLE, ["N", 2])],
        [helper.make_tensor_value_info("e_hat", TensorProto.FLOAT, ["N", 1])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    helper.set_model_props(model, {"dbw_gateway": meta.to_json()})
    path = tmp_path / "double.onnx"
    onnx.save(model, str(path))
    with pytest.raises(UserError, match=r"tensor\(double\), expected tensor\(float\)"):
        OnnxPredictor(path, meta)
