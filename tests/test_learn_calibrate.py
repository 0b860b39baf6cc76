"""`dbw-gateway calibrate` end to end on a plant the shipped model was not trained on.

The plant: the simulator's MKZ with a steering ECU of 0.30 s transport delay and a 0.05 s lag (the
shipped model was trained on 0.20 s and 0.01 s). Short rich-excitation drives through the real
gateway loop in pass-through, logged to .blf, are calibrated with two starts; the calibrated model
must beat the shipped one on this car's held-out windows, its config must pass `dbw-gateway check`,
the fitted actuator must be near the plant's, and the closed-loop estimate must have driven every
gateway (its numbers are reported, see the test's note).
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from dbw_gateway.errors import UserError
from dbw_gateway.learn.calibrate import calibrate
from dbw_gateway.sim.params import EcuParams, SimParams
from dbw_gateway.sim.runner import run_lockstep, settings_from_config
from dbw_gateway.sim.scenarios import get_scenario

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config" / "gateway.yaml"
PLANT_DELAY_S = 0.30
PLANT_LAG_S = 0.05
DRIVE_S = 25.0


def _drive(path: Path, noise_seed: int, scenario: str = "rich", delay_s: float = PLANT_DELAY_S,
           lag_s: float = PLANT_LAG_S, **params) -> Path:
    """One drive of the test plant through the gateway in pass-through, logged to `path`."""
    sim = dataclasses.replace(SimParams(), ecu=dataclasses.replace(EcuParams(), tau_s=delay_s, lag_s=lag_s))
    settings = settings_from_config(CONFIG, seed=noise_seed, params=sim)
    run_lockstep(get_scenario(scenario, **params), settings, log_path=path)
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> list[Path]:
    folder = tmp_path_factory.mktemp("calibrate_logs")
    return [_drive(folder / f"rich_{k}.blf", k, duration_s=DRIVE_S, seed=20 + k) for k in range(1, 4)]


@pytest.fixture(scope="module")
def calibrated(logs, tmp_path_factory):
    out = tmp_path_factory.mktemp("calibrated")
    return calibrate(logs, CONFIG, out, starts=2, progress=False, sim_check=True, sim_seeds=(1,)), out


def test_calibrated_model_beats_the_shipped_one_on_this_car(calibrated):
    result, out = calibrated
    assert result.model_path == out / "model.onnx" and result.model_path.is_file()
    # Fig. 7's τ includes the lag (and the ECU's one-step line): between the delay and delay + lag + T
    assert PLANT_DELAY_S - 1e-9 <= result.tau_s <= PLANT_DELAY_S + PLANT_LAG_S + 0.05 + 1e-9
    rows = {row["predictor"]: row for row in result.table}
    chosen = next(row for row in result.table if row.get("chosen"))
    assert chosen["predictor"] == result.chosen
    shipped = next(row for name, row in rows.items() if name.startswith("input config's model"))
    assert chosen["ce"] > shipped["ce"] + 0.05
    trivial = [rows[name]["ce"] for name in ("current_error", "command_change") if name in rows]
    assert "current_error" in rows and chosen["ce"] >= max(trivial)   # u2(t) − u2(t − τ) needs taps > τ/T


def test_written_config_passes_check_and_pins_the_model(calibrated):
    result, out = calibrated
    check = subprocess.run([sys.executable, "-m", "dbw_gateway.cli", "check", str(result.config_path)],
                           capture_output=True, text=True, cwd=REPO, timeout=120)
    assert check.returncode == 0, check.stderr
    from dbw_gateway.config import load_config
    from dbw_gateway.digest import file_sha256

    config = load_config(result.config_path)
    assert config.model is not None and config.model.path.resolve() == result.model_path.resolve()
    assert config.model.sha256 == file_sha256(result.model_path)
    mode = getattr(config.compensator, "mode", None)
    assert mode == "shadow" if mode is not None else config.compensator.enabled is False


def test_report_has_the_figures_tables_and_closed_loop(calibrated):
    result, out = calibrated
    text = result.report_path.read_text()
    for needle in ("Fig. 7", "Table I", "Table II", "Closed-loop estimate", "linear LS", "trivial: u2(t) − θ(t)"):
        assert needle in text
    assert (out / "fig7_delay.png").stat().st_size > 1000 and (out / "table1_pca.png").stat().st_size > 1000
    fit = result.report["actuator_fit"]
    assert abs(fit["delay_s"] - PLANT_DELAY_S) <= 0.03
    assert fit["lag_s"] <= 0.12


def test_closed_loop_estimate_drives_every_gateway_on_the_fitted_plant(calibrated):
    """The estimate is reported, not asserted to favour the calibrated model: with the input config's
    gains, the calibrated models (τ 0.30 s) did worse here than the shipped one (τ 0.20 s) although
    they predict better (docs/learning.md, "calibrate")."""
    result, out = calibrated
    rows = result.report["closed_loop"]
    variants = {r["variant"] for r in rows}
    assert {"original", "input model", f"calibrated ({result.chosen}, chosen)"} <= variants
    assert len(variants) == 4                                   # the other kind's best candidate too
    assert all(r["completed"] and r["max_abs_lateral_error_m"] > 0 for r in rows)
    original = next(r for r in rows if r["variant"] == "original")
    assert original["max_abs_lateral_error_m"] > 1.0            # this plant is hard for the planner alone
    assert (out / "candidates").is_dir()


def test_short_log_is_refused_with_how_much_more(logs, tmp_path):
    short = _drive(tmp_path / "short.blf", 9, duration_s=20.0, seed=40)
    with pytest.raises(UserError, match=r"calibrate needs at least 60 s \([0-9.]+ s more driving\)"):
        calibrate([short], CONFIG, tmp_path / "out", starts=1, progress=False, sim_check=False)


def test_straight_drives_are_refused_for_too_little_excitation(tmp_path):
    # the simulator's default plant: on a straight its planner barely steers (a 0.3 s delay would make
    # it weave, which is excitation)
    drives = [_drive(tmp_path / f"straight_{k}.blf", k, scenario="straight", delay_s=0.2, lag_s=0.01)
              for k in range(1, 3)]
    with pytest.raises(UserError, match="too little steering excitation"):
        calibrate(drives, CONFIG, tmp_path / "out", starts=1, progress=False, sim_check=False)


def test_cli_exit_2_and_one_line_for_a_missing_signal(logs, tmp_path):
    config = tmp_path / "no_torque.yaml"
    text = CONFIG.read_text().replace("../dbc/", str(REPO / "dbc") + "/").replace(
        "../models/", str(REPO / "models") + "/")
    config.write_text(text.replace("  torque:         {message: SteeringReport, signal: TORQUE}\n", ""))
    result = subprocess.run([sys.executable, "-m", "dbw_gateway.cli", "calibrate", *map(str, logs), "-c", str(config),
                             "-o", str(tmp_path / "out"), "--no-progress", "--no-sim-check", "--starts", "1"],
                            capture_output=True, text=True, cwd=REPO, timeout=300)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "torque" in lines[0] and "Traceback" not in result.stderr
