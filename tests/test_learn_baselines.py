"""`train --export-baselines`: BP, NARX and LSTM ensembles the gateway loads like the TDNN.

A tiny training (a 40 s synthetic log, one start, a few epochs) exports the three networks; each file
must pass the gateway's own model check, load into the control path's predictor, and give what the
training library (scikit-learn, torch) gives on the held-out windows, fed in the gateway's flat
tap-major layout.
"""

from __future__ import annotations

import argparse
import importlib.util

import numpy as np
import pytest

from dbw_gateway.config import validate_model_file
from dbw_gateway.errors import UserError
from dbw_gateway.learn.canlog import decode_log
from dbw_gateway.learn.carconfig import load_learn_config
from dbw_gateway.learn.export import onnx_predict
from dbw_gateway.learn.metrics import evaluate
from dbw_gateway.learn.shipping import export_network
from dbw_gateway.learn.synthlog import write_synthetic_log
from dbw_gateway.learn.table import build_table
from dbw_gateway.learn.train import add_parser, run, settings_from_args
from dbw_gateway.learn.training import train_all
from dbw_gateway.model_meta import KNOWN_FEATURES
from dbw_gateway.predictor import OnnxPredictor

from .conftest import DBC_PATH, DEFAULT_CONFIG

FEATURES = ("command_in", "measured_angle", "torque", "speed")
TAPS = 4
TAU_S = 0.2
PERIOD = 0.05
HAS_TORCH = importlib.util.find_spec("torch") is not None
NETWORKS = ["bp", "narx",
            pytest.param("lstm", marks=pytest.mark.skipif(not HAS_TORCH, reason="torch is not installed "
                                                                               "(the LSTM needs the lstm extra)"))]
TRAIN_ARGS = ["--features", ",".join(FEATURES), "--taps", str(TAPS), "--tau", str(TAU_S), "--starts", "1",
              "--max-iter", "30", "--lstm-starts", "1", "--lstm-epochs", "2", "--lstm-threads", "1",
              "--table2-sizes", "", "--no-progress", "--seed", "0"]


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers())
    return parser.parse_args(["train", *argv])


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    folder = tmp_path_factory.mktemp("baselines")
    log = folder / "drive.blf"
    write_synthetic_log(log, DBC_PATH, duration_s=40.0, seed=2)
    table = build_table([decode_log(log, load_learn_config(DEFAULT_CONFIG))], period_s=PERIOD)
    path = folder / "drive.npz"
    table.save_npz(path)
    return table, path


@pytest.fixture(scope="module")
def exported(dataset, tmp_path_factory):
    """Train the three networks once, export each; (models, train windows, test windows, paths)."""
    table, _ = dataset
    networks = "bp,narx,lstm" if HAS_TORCH else "bp,narx"
    args = _parse(["unused.npz", "-o", "unused", *TRAIN_ARGS, "--networks", networks])
    tau_steps = int(round(TAU_S / PERIOD))
    result = train_all(table, settings_from_args(args), tau_steps)
    report, train_w, test_w = result.report, result.train_w, result.test_w
    models = {n: m for n, m in result.models.items() if n != "linear"}
    report["training_data_sha256"] = "0" * 64
    folder = tmp_path_factory.mktemp("export")
    paths, records = {}, {}
    for network in models:
        records[network] = export_network(network, models[network], FEATURES, TAPS, tau_steps, PERIOD, report,
                                          train_w, test_w, folder / f"{network}.onnx")
        paths[network] = folder / f"{network}.onnx"
    return models, train_w, test_w, paths, records


def _gateway_inputs(network: str, windows) -> np.ndarray:
    """The flat tap-major vector the gateway's delay line holds for this network (built here, not by train)."""
    per_tap = windows.x.reshape(len(windows), TAPS, len(FEATURES) + 1)   # features + error_in per tap
    if network == "bp":
        return per_tap[:, 0, :len(FEATURES)]
    if network == "narx":
        return per_tap.reshape(len(windows), -1)
    return per_tap[:, :, :len(FEATURES)].reshape(len(windows), -1)


def _library_prediction(network: str, model, windows) -> np.ndarray:
    if network == "lstm":
        per_tap = windows.x.reshape(len(windows), TAPS, len(FEATURES) + 1)
        return model.predict(per_tap[:, ::-1, :len(FEATURES)].copy())   # oldest first, as trained
    return model.predict(_gateway_inputs(network, windows))


def test_error_in_is_the_gateways_derived_feature(exported):
    _, train_w, _, _, _ = exported
    per_tap = train_w.x.reshape(len(train_w), TAPS, len(FEATURES) + 1)
    command, angle = per_tap[:, :, FEATURES.index("command_in")], per_tap[:, :, FEATURES.index("measured_angle")]
    np.testing.assert_allclose(per_tap[:, :, -1], command - angle, atol=1e-12)   # u2 − θ, at every tap


@pytest.mark.parametrize("network", NETWORKS)
def test_onnxruntime_matches_the_training_library(exported, network):
    models, _, test_w, paths, records = exported
    x = _gateway_inputs(network, test_w)
    expected = _library_prediction(network, models[network], test_w)
    assert len(test_w) > 100
    assert np.std(expected) > 1e-3          # a trained model, not a constant
    np.testing.assert_allclose(onnx_predict(paths[network], x), expected, atol=1e-5, rtol=0)
    assert records[network]["max_abs_diff_vs_training_library"] <= 1e-5


@pytest.mark.parametrize("network", NETWORKS)
def test_the_gateway_loads_each_baseline(exported, network):
    models, train_w, test_w, paths, _ = exported
    model = validate_model_file(paths[network], None)
    meta = model.metadata
    assert meta.network == network
    expected_features = (*FEATURES, "error_in") if network == "narx" else FEATURES
    assert meta.features == expected_features and set(meta.features) <= set(KNOWN_FEATURES)
    assert meta.taps == (1 if network == "bp" else TAPS)
    assert meta.tau_s == pytest.approx(TAU_S) and meta.period_s == pytest.approx(PERIOD)
    tap0 = train_w.x[:, :len(expected_features)]
    np.testing.assert_allclose(meta.input_min, tap0.min(axis=0))
    np.testing.assert_allclose(meta.input_max, tap0.max(axis=0))
    expected = _library_prediction(network, models[network], test_w)
    assert meta.metrics["test"]["all"]["cc"] == pytest.approx(evaluate(test_w.y, expected)["cc"], abs=1e-9)
    assert meta.metrics["test_samples"] == len(test_w)
    assert ("torch" in meta.versions) == (network == "lstm")
    predictor = OnnxPredictor(paths[network], meta)        # the control path: batch of one, IO binding
    x = _gateway_inputs(network, test_w)
    for i in (0, len(test_w) // 2, len(test_w) - 1):
        assert predictor.predict(x[i]) == pytest.approx(float(expected[i]), abs=1e-5)


@pytest.mark.skipif(not HAS_TORCH, reason="torch is not installed (the LSTM needs the lstm extra)")
def test_train_cli_writes_the_three_files(dataset, tmp_path, capsys):
    _, path = dataset
    folder = tmp_path / "baselines"
    args = _parse([str(path), "-o", str(tmp_path / "t"), *TRAIN_ARGS, "--networks", "bp,narx,lstm",
                   "--lstm-epochs", "1", "--export-baselines", str(folder)])
    assert run(args) == 0
    assert sorted(p.name for p in folder.iterdir()) == ["bp.onnx", "linear.onnx", "lstm.onnx", "narx.onnx"]
    import json

    report = json.loads((tmp_path / "t.json").read_text())
    for network in ("bp", "narx", "lstm", "linear"):
        record = report["baselines"][network]
        assert record["max_abs_diff_vs_training_library"] <= (1e-5 if network == "lstm" else 1e-6)
        assert validate_model_file(folder / f"{network}.onnx", None).metadata.training_data_sha256 == \
            report["training_data_sha256"]
    assert "lstm:" in capsys.readouterr().out


def test_export_baselines_with_only_the_tdnn_writes_the_linear_model(dataset, tmp_path):
    _, path = dataset
    args = _parse([str(path), "-o", str(tmp_path / "t"), *TRAIN_ARGS, "--networks", "tdnn",
                   "--export-baselines", str(tmp_path / "b")])
    assert run(args) == 0
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == ["linear.onnx"]
    meta = validate_model_file(tmp_path / "b" / "linear.onnx", None).metadata
    assert meta.network == "linear" and meta.features == FEATURES and meta.taps == TAPS


def test_bad_networks_and_sizes_are_user_errors(dataset, tmp_path):
    _, path = dataset
    for extra, match in ((["--networks", "tdnn,gru"], "unknown network 'gru'"),
                         (["--table2-sizes", "5989,x"], "--table2-sizes"), (["--taps", "0"], "--taps")):
        with pytest.raises(UserError, match=match):
            run(_parse([str(path), "-o", str(tmp_path / "t"), *TRAIN_ARGS, *extra]))
