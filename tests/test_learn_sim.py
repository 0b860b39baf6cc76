"""The pipeline on the simulator's own CAN logs: delay recovered, TDNN beats BP, export reproduces it.

One short lockstep run (rich excitation, about 2 minutes of driving, transport delay set to 0.30 s so the answer is
not the paper's default) through the real gateway loop in pass-through, logged to .blf.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from dbw_gateway.learn.analyze import delay_report
from dbw_gateway.learn.canlog import decode_log
from dbw_gateway.learn.carconfig import load_learn_config
from dbw_gateway.learn.delay import shift_rmse_curve
from dbw_gateway.learn.export import export_ensemble, onnx_predict
from dbw_gateway.learn.table import build_table
from dbw_gateway.learn.train_settings import TrainSettings
from dbw_gateway.learn.training import InputViews, train_all
from dbw_gateway.model_meta import KNOWN_FEATURES, ModelMetadata

from .conftest import DEFAULT_CONFIG, REPO

CONFIGURED_TAU = 0.30
PERIOD = 0.05
# A command acts one 10 ms plant step after τ (the ECU's delay line is exact since it was fixed, one
# step longer than before), and the 50 ms table interpolates the held command linearly, which moves the
# RMSE minimum later by up to half a period (docs/simulator.md, "The identified delay's offset").
PLANT_STEP = 0.01


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    from dbw_gateway.sim.params import EcuParams, SimParams
    from dbw_gateway.sim.runner import run_lockstep, settings_from_config
    from dbw_gateway.sim.scenarios import get_scenario

    log = tmp_path_factory.mktemp("sim") / "rich.blf"
    settings = settings_from_config(DEFAULT_CONFIG, seed=3, params=SimParams(ecu=EcuParams(tau_s=CONFIGURED_TAU)))
    result = run_lockstep(get_scenario("rich", duration_s=120.0, seed=11), settings, log_path=log)
    table = build_table([decode_log(log, load_learn_config(DEFAULT_CONFIG))], period_s=PERIOD)
    return result, log, table


def test_delay_analysis_recovers_the_configured_delay(sim_run):
    result, _, table = sim_run
    report = delay_report(table)
    assert CONFIGURED_TAU <= report["ours"]["tau_s"] <= CONFIGURED_TAU + PLANT_STEP + PERIOD + 1e-9
    assert CONFIGURED_TAU <= report["xcorr"]["tau_s"] <= CONFIGURED_TAU + PLANT_STEP + PERIOD
    assert report["xcorr"]["trusted"]
    # the share explained by the delay, from CAN, matches the simulator's ground truth (10 ms, unquantised)
    truth = shift_rmse_curve(result.t, result.u, result.sw_angle_measured, shifts_s=[0.0, CONFIGURED_TAU])
    assert report["ours"]["share_explained"] == pytest.approx(truth.share_explained, abs=0.05)
    assert report["ours"]["split_rmse_curve"] > report["ours"]["split_rmse_straight"]


SETTINGS = TrainSettings(features=("command_in", "measured_angle", "torque", "speed"), networks=("bp", "tdnn"),
                         table2_sizes=(), starts=3, max_iter=200, lstm_epochs=2, seed=0, progress=False)


@pytest.fixture(scope="module")
def trained(sim_run):
    _, _, table = sim_run
    tau_steps = int(round(CONFIGURED_TAU / PERIOD))
    result = train_all(table, SETTINGS, tau_steps)
    return (result.report, result.tdnn, result.train_w, result.test_w, result.predictions), SETTINGS.features


def test_tdnn_beats_bp_on_held_out_curve_data(trained):
    (report, _, _, test_w, _), _ = trained
    assert test_w.curve.sum() > 50
    cc_tdnn = report["networks"]["tdnn"]["test"]["curve"]["cc"]
    cc_bp = report["networks"]["bp"]["test"]["curve"]["cc"]
    assert cc_tdnn > cc_bp
    assert cc_tdnn > 0.8


def test_exported_model_reproduces_the_trained_ensemble(trained, tmp_path):
    from dbw_gateway.predictor import load_predictor

    (report, tdnn, train_w, test_w, _), features = trained
    n = len(features)
    metadata = ModelMetadata(network="tdnn", features=features, taps=8, period_s=PERIOD, tau_s=CONFIGURED_TAU,
                             input_min=tuple(train_w.x[:, :n].min(axis=0)),
                             input_max=tuple(train_w.x[:, :n].max(axis=0)), metrics={"cc": 1.0})
    path = export_ensemble(tdnn, metadata, tmp_path / "tdnn.onnx")
    x_test = InputViews(test_w, n).inputs("tdnn")
    np.testing.assert_allclose(onnx_predict(path, x_test), tdnn.predict(x_test), atol=1e-6, rtol=0)
    predictor, loaded = load_predictor(path)       # the gateway's own loader accepts it
    assert loaded.features == features and set(loaded.features) <= set(KNOWN_FEATURES)
    assert predictor.predict(x_test[0]) == pytest.approx(float(tdnn.predict(x_test[:1])[0]), abs=1e-5)


@pytest.mark.slow
def test_train_cli_end_to_end(sim_run, tmp_path):
    _, _, table = sim_run
    dataset = tmp_path / "rich.npz"
    table.save_npz(dataset)
    model = tmp_path / "m.onnx"
    result = subprocess.run([sys.executable, "-m", "dbw_gateway.cli", "train", str(dataset), "-o", str(tmp_path / "t"),
                             "--export", str(model), "--starts", "2", "--max-iter", "60", "--lstm-epochs", "2",
                             "--table2-sizes", "300,100", "--no-progress"],
                            capture_output=True, text=True, cwd=REPO, timeout=300)
    assert result.returncode == 0, result.stderr
    report = json.loads((tmp_path / "t.json").read_text())
    assert report["tau_source"].startswith("Fig. 7") and abs(report["tau_s"] - CONFIGURED_TAU) <= PERIOD + 1e-9
    assert {row["network"] for row in report["table2"]} == {"bp", "tdnn", "narx", "lstm", "linear", "current_error",
                                                            "command_change"}
    assert report["export"]["max_abs_diff_vs_sklearn"] <= 1e-6
    assert (tmp_path / "t_fig9.png").stat().st_size > 1000
