"""`dbw-gateway calibrate` end to end on a plant the shipped model was not trained on.

The plant: the simulator's MKZ with a steering ECU of 0.30 s transport delay and a 0.05 s lag (the
shipped model was trained on 0.20 s and 0.01 s). Three 80 s rich-excitation drives (the shortest
we found for which a calibrated TDNN stays on the road here: with 3 x 25-50 s every candidate left it)
through the real gateway loop in pass-through, logged to .blf, are calibrated with two starts; the best calibrated
candidate must beat the shipped model on this car's held-out windows, its config must pass `dbw-gateway check`,
the fitted actuator must be near the plant's, and the closed-loop estimate must have driven every
gateway on tuning seeds, and what is shipped must be the candidate that estimate drove best.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

from dbw_gateway.errors import UserError
from dbw_gateway.learn.actuator_fit import ActuatorFit
from dbw_gateway.learn.calibrate import (
    CRITERION_CE,
    CRITERION_CLOSED_LOOP,
    CRITERION_INPUT_MODEL,
    _keep_input_model,
    calibrate,
    candidate_name,
    choose_candidate,
)
from dbw_gateway.learn.simcheck import closed_loop_estimate, score_variants
from dbw_gateway.sim.params import EcuParams, SimParams
from dbw_gateway.sim.runner import run_lockstep, settings_from_config
from dbw_gateway.sim.scenarios import get_scenario

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "config" / "gateway.yaml"
PLANT_DELAY_S = 0.30
PLANT_LAG_S = 0.05
DRIVE_S = 80.0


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
    return calibrate(logs, CONFIG, out, starts=2, progress=False, sim_check=True, sim_seeds=(101,)), out


def test_calibrated_candidates_predict_this_car_better_than_the_shipped_model(calibrated):
    result, out = calibrated
    assert result.model_path == out / "model.onnx" and result.model_path.is_file()
    # Fig. 7's τ includes the lag (and the ECU's one-step line): between the delay and delay + lag + T
    assert PLANT_DELAY_S - 1e-9 <= result.tau_s <= PLANT_DELAY_S + PLANT_LAG_S + 0.05 + 1e-9
    rows = {row["predictor"]: row for row in result.table}
    chosen = next(row for row in result.table if row.get("chosen"))
    assert chosen["predictor"] == result.chosen
    shipped = next(row for name, row in rows.items() if name.startswith("input config's model"))
    best_ce = max(row["ce"] for row in result.table if row["candidate"])
    assert best_ce > shipped["ce"] + 0.05
    trivial = [rows[name]["ce"] for name in ("current_error", "command_change") if name in rows]
    assert "current_error" in rows and best_ce >= max(trivial)   # u2(t) − u2(t − τ) needs taps > τ/T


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
    """The estimate drives pass-through, the input model and every candidate on tuning seeds only."""
    result, out = calibrated
    rows = result.report["closed_loop"]
    variants = {r["variant"] for r in rows}
    candidates = [r for r in result.table if r["candidate"]]
    assert {"original", "input model"} | {candidate_name(r) for r in candidates} == variants
    assert {r["seed"] for r in rows} == {101}
    assert all(r["max_abs_lateral_error_m"] > 0 for r in rows)
    original = next(r for r in rows if r["variant"] == "original")
    assert original["max_abs_lateral_error_m"] > 1.0            # this plant is hard for the planner alone
    assert all((out / r["exported"]).is_file() for r in candidates)


def test_the_closed_loop_estimate_chooses_when_it_runs(calibrated):
    """What is shipped is the eligible candidate with the smallest closed-loop cost (max |e| and RMS rate,
    each relative to pass-through), whatever CE says;
    the report names the criterion and shows both the open-loop and the closed-loop columns."""
    result, out = calibrated
    scores = result.report["closed_loop_scores"]
    candidates = [r for r in result.table if r["candidate"]]
    eligible = [r for r in candidates if scores[candidate_name(r)]["eligible"]]
    chosen = next(r for r in result.table if r.get("chosen"))
    if eligible:
        best = min(eligible, key=lambda r: (scores[candidate_name(r)]["cost"],
                                            scores[candidate_name(r)]["mean_max_abs_lateral_error_m"]))
        assert chosen is best and result.criterion == CRITERION_CLOSED_LOOP
    else:
        assert result.criterion.startswith(CRITERION_CE) and chosen["ce"] == max(r["ce"] for r in candidates)
    assert result.model_path.read_bytes() == (out / chosen["exported"]).read_bytes()
    text = result.report_path.read_text()
    assert "by the **closed-loop estimate**" in text or "by **held-out CE**" in text
    assert "closed loop: mean max" in text and "| CE |" in text


def test_choice_follows_the_closed_loop_estimate_and_ce_without_it():
    """The rule on hand-made rows: CE prefers the linear model, the closed loop the TDNN."""
    rows = [{"predictor": "tdnn", "feature_set": "default", "ce": 0.88, "candidate": True},
            {"predictor": "linear", "feature_set": "default", "ce": 0.95, "candidate": True},
            {"predictor": "current_error", "feature_set": "default", "ce": 0.99, "candidate": False}]

    def run(variant, max_e, rate, completed=True):
        return {"variant": variant, "seed": 101, "max_abs_lateral_error_m": max_e, "rms_lateral_error_m": 0.0,
                "rms_sw_rate_rad_s": rate, "completed": completed}

    closed = [run("original", 0.30, 1.0), run(candidate_name(rows[0]), 0.11, 0.7),
              run(candidate_name(rows[1]), 0.17, 0.7)]
    assert choose_candidate(rows, {}) == (rows[1], CRITERION_CE)
    assert choose_candidate(rows, score_variants(closed)) == (rows[0], CRITERION_CLOSED_LOOP)
    # both figures count: a smaller max |e| bought with much more steering activity loses
    costly = [closed[0], run(candidate_name(rows[0]), 0.11, 0.95), run(candidate_name(rows[1]), 0.13, 0.6)]
    assert choose_candidate(rows, score_variants(costly)) == (rows[1], CRITERION_CLOSED_LOOP)
    # a candidate that leaves the road (max |e| > 2 m) is not eligible, however much better than a
    # pass-through that left it too: the estimate then ranks failures
    off_road = [run("original", 20.0, 1.0), run(candidate_name(rows[0]), 9.0, 0.7),
                run(candidate_name(rows[1]), 12.0, 0.7)]
    best, criterion = choose_candidate(rows, score_variants(off_road))
    assert best is rows[1] and criterion.startswith(CRITERION_CE) and criterion != CRITERION_CE
    # a candidate that steers more than 10 % harder than pass-through, or fails a seed, is not eligible
    closed[1] = run(candidate_name(rows[0]), 0.11, 1.2)
    assert choose_candidate(rows, score_variants(closed)) == (rows[1], CRITERION_CLOSED_LOOP)
    closed[2] = run(candidate_name(rows[1]), 0.17, 0.7, completed=False)
    best, criterion = choose_candidate(rows, score_variants(closed))
    assert best is rows[1] and criterion.startswith(CRITERION_CE) and criterion != CRITERION_CE


def test_the_closed_loop_estimate_refuses_evaluation_seeds(logs, tmp_path):
    with pytest.raises(UserError, match=r"seeds \[1\] are not tuning seeds"):
        closed_loop_estimate(CONFIG, {"original": None}, ActuatorFit(0.2, 0.01, 0.21, 0.01, 0.0, 0.0, 1), (1,))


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


def test_the_calibrated_gateway_beats_the_shipped_one_on_this_car(calibrated):
    """Issue 11's test: on the test plant itself (its true 0.30 s delay and 0.05 s lag, not the fitted
    actuator), DLC at the rule's k, full correction, on tuning seed 102 (the choice saw only 101): the
    calibrated model's closed-loop cost (max |e| and RMS rate relative to pass-through) is lower than
    the shipped model's, and it keeps the car closer to the path."""
    from dbw_gateway.config import load_config

    result, _ = calibrated
    shipped = Path(load_config(CONFIG).model.path)
    plant = ActuatorFit(PLANT_DELAY_S, PLANT_LAG_S, PLANT_DELAY_S, 0.0, 0.0, 0.0, 1)
    rows = closed_loop_estimate(CONFIG, {"original": None, "shipped": shipped, "calibrated": result.model_path},
                                plant, seeds=(102,))
    scores = score_variants([r.to_dict() for r in rows])
    assert scores["calibrated"].completed and scores["shipped"].completed
    assert scores["calibrated"].cost < scores["shipped"].cost
    assert scores["calibrated"].mean_max_abs_lateral_error_m < scores["shipped"].mean_max_abs_lateral_error_m


def test_the_input_model_is_kept_when_no_candidate_stays_on_the_road():
    """CE would ship a candidate that left the road on the fitted plant; the input model stayed on it."""
    rows = [{"predictor": "tdnn", "feature_set": "default", "ce": 0.88, "candidate": True},
            {"predictor": "linear", "feature_set": "default", "ce": 0.95, "candidate": True},
            {"predictor": "input config's model", "feature_set": "—", "ce": 0.5, "candidate": False,
             "variant": "input model"}]

    def run(variant, max_e):
        return {"variant": variant, "seed": 101, "max_abs_lateral_error_m": max_e, "rms_lateral_error_m": 0.0,
                "rms_sw_rate_rad_s": 1.0, "completed": True}

    off_road = score_variants([run("original", 20.0), run(candidate_name(rows[0]), 9.0),
                               run(candidate_name(rows[1]), 12.0), run("input model", 0.5)])
    best, criterion = choose_candidate(rows, off_road)
    assert _keep_input_model(rows, off_road, criterion, Path("shipped.onnx")) is rows[2]
    assert _keep_input_model(rows, off_road, criterion, None) is None
    on_road = score_variants([run("original", 20.0), run(candidate_name(rows[0]), 0.4), run("input model", 0.5)])
    best, criterion = choose_candidate(rows, on_road)
    assert criterion == CRITERION_CLOSED_LOOP and _keep_input_model(rows, on_road, criterion, Path("x")) is None
    both_off = score_variants([run("original", 20.0), run(candidate_name(rows[0]), 9.0), run("input model", 3.0)])
    best, criterion = choose_candidate(rows, both_off)
    assert _keep_input_model(rows, both_off, criterion, Path("x")) is None


def test_from_short_logs_a_candidate_must_beat_the_input_model_to_be_shipped():
    """Under LEARNED_VALID_S of aligned data a candidate that stays on the road but does worse than the
    input model in the estimate is not shipped; with enough data the closed-loop choice stands."""
    from dbw_gateway.learn.calibrate import LEARNED_VALID_S

    rows = [{"predictor": "tdnn", "feature_set": "default", "ce": 0.88, "candidate": True},
            {"predictor": "input config's model", "feature_set": "—", "ce": 0.5, "candidate": False,
             "variant": "input model"}]

    def run(variant, max_e):
        return {"variant": variant, "seed": 101, "max_abs_lateral_error_m": max_e, "rms_lateral_error_m": 0.0,
                "rms_sw_rate_rad_s": 1.0, "completed": True}

    worse = score_variants([run("original", 20.0), run(candidate_name(rows[0]), 0.68), run("input model", 0.49)])
    best, criterion = choose_candidate(rows, worse)
    assert criterion == CRITERION_CLOSED_LOOP and best is rows[0]
    assert _keep_input_model(rows, worse, criterion, Path("x"), 88.0, best) is rows[1]
    assert _keep_input_model(rows, worse, criterion, Path("x"), LEARNED_VALID_S, best) is None
    better = score_variants([run("original", 20.0), run(candidate_name(rows[0]), 0.40), run("input model", 0.49)])
    best, criterion = choose_candidate(rows, better)
    assert _keep_input_model(rows, better, criterion, Path("x"), 88.0, best) is None


@pytest.mark.slow
def test_too_short_logs_keep_the_input_model_and_say_how_much_more(tmp_path):
    """Issue 11's first plant: three 25 s drives (88 s aligned). No calibrated candidate does better than
    the input model on the fitted plant (with kp 0.6 / ki 0.5 every one left its road; with kp 0.7 / ki 0
    a TDNN stays on it, 0.68 m against the input model's 0.49 m); calibrate keeps the input model and
    says, in one line, how much more driving to record."""
    from dbw_gateway.config import load_config

    drives = [_drive(tmp_path / f"rich_{k}.blf", k, duration_s=25.0, seed=20 + k) for k in range(1, 4)]
    result = calibrate(drives, CONFIG, tmp_path / "out", starts=2, progress=False, sim_check=True,
                       sim_seeds=(101,))
    assert result.criterion == CRITERION_INPUT_MODEL
    assert result.model_path.read_bytes() == Path(load_config(CONFIG).model.path).read_bytes()
    assert len(result.warning.splitlines()) == 1
    assert "kept the input config's model" in result.warning and "s more driving" in result.warning
    assert "did better than it" in result.warning or "stayed on the road" in result.warning
