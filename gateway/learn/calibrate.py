"""`dbw-gateway calibrate LOG... -c CONFIG -o DIR`: fit the gateway to the car its logs come from.

From drives of the target car (any python-can log format; the gateway's own shadow-mode recordings
included) this runs the paper's offline method end to end and writes what the car needs:

1. decode and align the logs (T = the config's compensator period; a 0.01 s grid for the delay);
   leave out the stretches where the wheel turned at the actuator's rate limit (a weaving car's: there
   θ shows the limit, not the delay, and Fig. 7's τ grows with them, 0.36 → 0.42-0.60 s); refuse, in one line, logs that are too short, steer too little, or lack a signal;
2. identify τ (Fig. 7's RMSE minimum, rounded to whole T) and check it against the cross-correlation;
3. Table I (PCA): its selection gives a second feature set beside the gateway's default one;
4. train the TDNN ensemble and the linear least-squares model on each feature set; score them on the
   held-out windows; Table II for this car (with the trivial predictors); export every candidate;
5. fit the simulator's `delay` actuator (delay, lag) to the logs and estimate the closed loop there
   (DLC at the tuning rule's look-ahead, tuning seeds): pass-through, the input config's model, every
   candidate;
6. choose: the candidate that drove the fitted plant best (simcheck.closed_loop_choice); with the
   estimate off (`--no-sim-check`), or no candidate eligible there, the best held-out CE. Why not CE
   alone: on the family's delay plants the linear model wins CE (0.953 against the TDNN's 0.88-0.90)
   and loses the closed loop; open-loop CE on pass-through logs does not rank closed-loop behaviour;
7. copy the choice (fused ONNX, full metadata) to DIR/model.onnx and write DIR/gateway.yaml (the input
   config with that model pinned by sha256, the compensator in shadow) and DIR/report.md.

The closed-loop estimate chooses on tuning seeds and is then no longer independent evidence for the
choice; `dbw-gateway evaluate` (evaluation seeds) is, and the gateway starts in shadow until someone
has read the report.
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UserError
from .train_settings import (
    DEFAULT_FEATURES,
    DEFAULT_STARTS,
    DEFAULT_TEST_FRACTION,
    TABLE2_SIZES,
    TrainSettings,
)

FINE_PERIOD_S = 0.01                     # Fig. 7's grid: the 0.02 s shift steps are exact on it
FIG7_MAX_SHIFT_S = 0.60                  # the paper's 0.40 s is too short for a slow car: delay + lag of
                                         # 0.30 + 0.05 s puts the minimum at the paper's edge
MIN_VALID_S = 60.0                       # aligned, fresh data: 70 % of it trains (≈ 840 windows at 0.05 s)
LEARNED_VALID_S = 200.0                  # aligned data a learned candidate needed to stay on the road in the
                                         # closed-loop estimate on issue 11's test plant (221 s: yes; 88-136 s:
                                         # every candidate left the road)
MIN_COMMAND_STD_RAD = math.radians(10.0)  # spread of the planner's command: below it the drives are
                                         # straight-line (the shipped training straights: 4.6°, curvy 84–120°)
MIN_DELAY_CONFIDENCE = 0.9               # cross-correlation peak: below it u and θ do not share one delay. With
                                         # the rate-limited rows out the family's 12 plants (delay, EPS,
                                         # hydraulic) give 0.999-1.000; with them in, 0.74-0.92 with the peak at
                                         # the search's edge (0.60 s, the true τ 0.29-0.36 s: a wrong delay);
                                         # unrelated angle (another drive's) -0.04-0.10, a held wheel 0.00
UNRELATED_CONFIDENCE = 0.5               # below it the angle does not follow the command at all
REQUIRED_ROLES = ("command_in", "measured_angle")
CANDIDATE_NETWORKS = ("tdnn", "linear")


@dataclass
class CalibrationResult:
    """What `calibrate` wrote and chose; `table` holds one row per candidate predictor and baseline
    (held-out CC / CE / RMSE on this car), the chosen one flagged."""

    model_path: Path
    config_path: Path
    report_path: Path
    tau_s: float
    chosen: str
    criterion: str = ""
    table: list[dict] = field(default_factory=list)
    report: dict = field(default_factory=dict)
    warning: str = ""


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "calibrate", help="fit delay, features and predictor to a car's logs; write model, config, report",
        description="From logs of the target car: identify tau, select features (PCA), train the TDNN and "
                    "linear predictors, choose by the closed-loop estimate on the simulator with the "
                    "actuator fitted to the logs (tuning seeds; held-out CE with --no-sim-check), export "
                    "ONNX, write DIR/model.onnx, "
                    "DIR/gateway.yaml (model pinned, compensator in shadow) and DIR/report.md.")
    parser.add_argument("logs", nargs="+", type=Path, help="CAN logs of the car (.blf, .asc, candump .log, ...)")
    parser.add_argument("-c", "--config", required=True, type=Path, help="the car's gateway YAML (buses, dbc, roles)")
    parser.add_argument("-o", "--output", required=True, type=Path, help="output directory")
    parser.add_argument("--starts", type=int, default=DEFAULT_STARTS,
                        help=f"TDNN trainings from random starts (default {DEFAULT_STARTS}; 3 is about 3x faster)")
    parser.add_argument("--no-sim-check", action="store_true",
                        help="skip the closed-loop estimate in the simulator (then held-out CE chooses)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    result = calibrate(list(args.logs), args.config, args.output, starts=args.starts,
                       progress=not args.no_progress, sim_check=not args.no_sim_check)
    chosen = next(row for row in result.table if row.get("chosen"))
    closed = chosen.get("closed_loop")
    loop = f", closed-loop mean max |e| {closed['mean_max_abs_lateral_error_m']:.3f} m" if closed else ""
    print(f"tau {result.tau_s:.2f} s; chosen {result.chosen} on the {chosen['feature_set']} features by "
          f"{result.criterion} (held-out CC {chosen['cc']:.3f}, CE {chosen['ce']:.3f}{loop})")
    print(f"wrote {result.model_path}, {result.config_path}, {result.report_path}")
    if result.warning:
        print(f"warning: {result.warning}", file=sys.stderr)
    return 0


def _progress(enabled: bool, total: int, desc: str):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="step")


def decode_logs(logs: list[Path], config, progress: bool) -> tuple[list, list[str]]:
    """Decode every log; roles other than the required ones are kept only where every log has them."""
    from .canlog import decode_log

    optional = [r for r in config.roles if r not in REQUIRED_ROLES and r != "command_out"] + \
        (["command_out"] if "command_out" in config.roles else [])
    bar = _progress(progress, len(logs), "decode")
    decoded = []
    for path in logs:
        decoded.append(decode_log(path, config, roles=[*REQUIRED_ROLES, *optional], optional=optional))
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    common = set(decoded[0].series)
    for log in decoded[1:]:
        common &= set(log.series)
    dropped = sorted({r for log in decoded for r in log.series} - common)
    for log in decoded:
        log.series = {r: s for r, s in log.series.items() if r in common}
    return decoded, dropped


def check_sufficient(table, fine, features: tuple[str, ...], delay: dict) -> None:
    """One line naming what is missing and how much more is needed (UserError, exit 2)."""
    missing = [f for f in features if f not in table.columns]
    if missing:
        raise UserError(f"logs lack signal(s) {', '.join(missing)} that the features need (map them under "
                        f"'roles' in the config, or log the bus that carries them)")
    valid = np.asarray(table["valid"], dtype=bool)
    valid_s = float(valid.sum()) * table.period_s
    if valid_s < MIN_VALID_S:
        raise UserError(f"logs hold {valid_s:.1f} s of aligned data with every signal fresh; calibrate needs at "
                        f"least {MIN_VALID_S:.0f} s ({MIN_VALID_S - valid_s:.1f} s more driving)")
    spread = float(np.std(np.asarray(table["command_in"], dtype=float)[valid]))
    if spread < MIN_COMMAND_STD_RAD:
        raise UserError(f"too little steering excitation: the command's spread is {math.degrees(spread):.1f} deg "
                        f"(std), calibrate needs at least {math.degrees(MIN_COMMAND_STD_RAD):.0f} deg: add "
                        f"drives with curves or lane changes")
    check_delay_identifiable(delay)


def check_delay_identifiable(delay: dict) -> None:
    """Refuse (UserError) when u and θ do not share one delay: the cross-correlation peak below
    `MIN_DELAY_CONFIDENCE`. The hint tells a wheel that does not follow the command (ECU not engaged,
    wrong signal) from one that follows it, but not by one delay (a limit the log did not show)."""
    confidence = float(delay["xcorr"]["confidence"])
    if confidence >= MIN_DELAY_CONFIDENCE:
        return
    hint = ("the angle does not follow the command: is the ECU engaged in these logs, are command_in and "
            "measured_angle the right signals?" if not confidence >= UNRELATED_CONFIDENCE else
            f"the angle follows the command, but not by one delay (peak at {delay['xcorr']['tau_s']:.2f} s): an "
            f"actuator limit the logs do not show as a rate pile-up, or drives that are mostly at the limit")
    raise UserError(f"the delay is not identifiable: command/angle cross-correlation peak {confidence:.2f}, "
                    f"calibrate needs at least {MIN_DELAY_CONFIDENCE} ({hint})")


def _feature_sets(table, pca_selected: tuple[str, ...]) -> dict[str, tuple[str, ...]]:
    sets: dict[str, tuple[str, ...]] = {"default": DEFAULT_FEATURES}
    from_pca = tuple(dict.fromkeys(["command_in", *pca_selected]))
    if set(from_pca) != set(DEFAULT_FEATURES) and all(f in table.columns for f in from_pca):
        sets["pca"] = from_pca
    return sets


def shipped_scores(model_path: Path, table, test_fraction: float) -> dict | None:
    """The input config's model on this car's held-out windows (at its own features, taps and τ)."""
    from .export import onnx_predict, read_metadata
    from .training import scores
    from .windows import make_windows, split_runs

    metadata = read_metadata(model_path)
    if abs(metadata.period_s - table.period_s) > 1e-9 or any(f not in table.columns for f in metadata.features):
        return None
    tau_steps = int(round(metadata.tau_s / metadata.period_s))
    _, test_runs = split_runs(table, test_fraction, metadata.taps + tau_steps + 1)
    windows = make_windows(table, metadata.features, metadata.taps, tau_steps, test_runs)
    return {"tau_s": metadata.tau_s, "features": list(metadata.features),
            "test": scores(windows.y, onnx_predict(model_path, windows.x), windows.curve)}


def calibrate(logs: list[Path], config_path: Path, out_dir: Path, *, starts: int = DEFAULT_STARTS,
              progress: bool = True, sim_check: bool = True,
              sim_seeds: tuple[int, ...] | None = None) -> CalibrationResult:
    """Everything above; returns what was written (see the module docstring). `sim_seeds`: the
    evaluation seeds of the closed-loop estimate (default `simcheck.SEEDS`)."""
    from ..config import load_config
    from .analyze import delay_report, pca_matrix
    from .carconfig import load_learn_config
    from .pca import contribution_rates
    from .shipping import export_network
    from .table import build_table
    from .training import datasets_sha256, train_all

    begin = time.perf_counter()
    timings: dict[str, float] = {}
    if not logs:
        raise UserError("no logs given")
    config_path, out_dir = Path(config_path), Path(out_dir)
    config = load_learn_config(config_path)
    gateway_config = load_config(config_path, validate_model=False)
    period = gateway_config.compensator.period_s
    input_model = _input_model(config_path)
    decoded, dropped = decode_logs([Path(p) for p in logs], config, progress)
    table = build_table(decoded, period_s=period)
    fine = build_table(decoded, period_s=FINE_PERIOD_S)
    rate_limited_share, rate_limit = _drop_rate_limited(table, fine)
    timings["decode_s"] = time.perf_counter() - begin

    delay = delay_report(fine, max_shift_s=FIG7_MAX_SHIFT_S)
    check_sufficient(table, fine, DEFAULT_FEATURES, delay)
    tau_identified = float(delay["ours"]["tau_s"])
    tau_steps = max(1, int(round(tau_identified / period)))
    matrix, candidates = pca_matrix(table)
    varying = np.std(matrix, axis=0) > 0       # a constant column (one speed all along) has no component
    matrix, candidates = matrix[:, varying], [f for f, keep in zip(candidates, varying, strict=True) if keep]
    pca_unscaled = contribution_rates(matrix, candidates, standardised=False)
    pca_standardised = contribution_rates(matrix, candidates, standardised=True)
    timings["analyze_s"] = time.perf_counter() - begin - timings["decode_s"]

    feature_sets = _feature_sets(table, tuple(pca_unscaled.selected))
    runs: dict[str, Any] = {}
    for name, features in feature_sets.items():
        settings = TrainSettings(features=features, networks=("tdnn",), starts=starts, progress=progress,
                                 table2_sizes=TABLE2_SIZES if name == "default" else (), ablation=False)
        runs[name] = train_all(table, settings, tau_steps)
    timings["train_s"] = time.perf_counter() - begin - timings["decode_s"] - timings["analyze_s"]

    rows: list[dict] = []
    for name, result in runs.items():
        for network in CANDIDATE_NETWORKS:
            test = result.report["networks"][network]["test"]["all"]
            rows.append({"predictor": network, "feature_set": name, "features": list(feature_sets[name]),
                         "cc": test["cc"], "ce": test["ce"], "rmse": test["rmse"], "candidate": True})
    for network in ("current_error", "command_change"):
        entry = runs["default"].report["networks"].get(network)
        if entry:
            test = entry["test"]["all"]
            rows.append({"predictor": network, "feature_set": "default", "features": list(DEFAULT_FEATURES),
                         "cc": test["cc"], "ce": test["ce"], "rmse": test["rmse"], "candidate": False})
    shipped = None
    if input_model is not None:
        shipped = shipped_scores(input_model, table, DEFAULT_TEST_FRACTION)
        if shipped is not None:
            test = shipped["test"]["all"]
            rows.append({"predictor": f"input config's model ({input_model.name}, τ "
                                      f"{shipped['tau_s']:.2f} s)", "feature_set": "—",
                         "features": shipped["features"], "cc": test["cc"], "ce": test["ce"],
                         "rmse": test["rmse"], "candidate": False, "variant": "input model"})
    out_dir.mkdir(parents=True, exist_ok=True)
    data_sha256 = datasets_sha256([str(p) for p in logs])
    for result in runs.values():
        result.report["training_data_sha256"] = data_sha256

    # every candidate is exported, so that the closed loop can drive each of them
    exports: dict[str, dict] = {}
    candidate_files: dict[str, Path] = {}
    for row in rows:
        if row["candidate"] and np.isfinite(row["ce"]):
            name = candidate_name(row)
            path = out_dir / "candidates" / f"{row['predictor']}-{row['feature_set']}.onnx"
            run = runs[row["feature_set"]]
            exports[name] = export_network(row["predictor"], run.models[row["predictor"]], tuple(row["features"]),
                                           run.report["taps"], tau_steps, period, run.report, run.train_w,
                                           run.test_w, path)
            candidate_files[name] = path
            row["exported"] = str(path.relative_to(out_dir))
    if not candidate_files:
        raise UserError("no predictor could be trained on these logs (every candidate's held-out CE is "
                        "undefined): record longer drives with more steering")
    timings["export_s"] = time.perf_counter() - begin - sum(timings.values())

    from .actuator_fit import fit_actuator
    from .calibrate_output import write_config, write_report

    fit = fit_actuator(fine, _report_period(decoded), rate_limit["rad_s"])
    closed_loop = None
    scores: dict[str, Any] = {}
    seeds: tuple[int, ...] = ()
    if sim_check:
        from .simcheck import SEEDS, closed_loop_estimate, score_variants

        seeds = SEEDS if sim_seeds is None else tuple(sim_seeds)
        variants: dict[str, Path | None] = {"original": None}
        if input_model is not None:
            variants["input model"] = input_model
        variants.update(candidate_files)
        bar = _progress(progress, len(variants) * len(seeds), "closed loop")
        closed_loop = [row.to_dict() for row in closed_loop_estimate(config_path, variants, fit, seeds, bar)]
        if bar is not None:
            bar.close()
        scores = score_variants(closed_loop)
        for row in rows:
            score = scores.get(candidate_name(row) if row["candidate"] else row.get("variant", ""))
            if score is not None:
                row["closed_loop"] = score.to_dict()
        timings["sim_check_s"] = time.perf_counter() - begin - sum(timings.values())
    best, criterion = choose_candidate(rows, scores)
    valid_s = float(np.sum(table["valid"])) * period
    kept = _keep_input_model(rows, scores, criterion, input_model, valid_s, best)
    warning = ""
    if kept is not None and input_model is not None:
        why = ("no calibrated candidate stayed on the road in the closed-loop estimate"
               if criterion != CRITERION_CLOSED_LOOP else
               "no calibrated candidate did better than it in the closed-loop estimate")
        best, criterion, source, export_record = kept, CRITERION_INPUT_MODEL, input_model, {"kept": str(input_model)}
        warning = (f"{why}: kept the input config's model ({input_model.name}); the logs hold {valid_s:.0f} s of "
                   f"aligned data, record about {max(LEARNED_VALID_S - valid_s, 0.0):.0f} s more driving and "
                   f"calibrate again")
    else:
        source, export_record = candidate_files[candidate_name(best)], exports[candidate_name(best)]
    best["chosen"] = True
    chosen = best["predictor"]
    model_path = out_dir / "model.onnx"
    shutil.copyfile(source, model_path)
    written_config = write_config(config_path, out_dir / "gateway.yaml", model_path)
    timings["total_s"] = time.perf_counter() - begin
    summary = {"logs": [str(p) for p in logs], "config": str(config_path), "period_s": period,
               "tau_identified_s": tau_identified, "tau_s": tau_steps * period, "delay": delay,
               "pca": {"unscaled": pca_unscaled.to_dict(), "standardised": pca_standardised.to_dict()},
               "feature_sets": {k: list(v) for k, v in feature_sets.items()}, "candidates": rows,
               "chosen": chosen, "chosen_features": list(best["features"]),
               "chosen_feature_set": best["feature_set"], "criterion": criterion, "sim_seeds": list(seeds),
               "closed_loop_scores": {k: v.to_dict() for k, v in scores.items()},
               "export": export_record, "train": runs["default"].report, "actuator_fit": fit.to_dict(),
               "closed_loop": closed_loop, "dropped_roles": dropped, "timings": timings,
               "shipped": shipped, "starts": starts, "valid_s": valid_s,
               "rate_limited_share": rate_limited_share, "rate_limit": rate_limit, "warning": warning}
    report_path = write_report(out_dir, summary, pca_unscaled, pca_standardised)
    return CalibrationResult(model_path=model_path, config_path=written_config, report_path=report_path,
                             tau_s=tau_steps * period, chosen=chosen, criterion=criterion, table=rows,
                             report=summary, warning=warning)


def candidate_name(row: dict) -> str:
    """A candidate's name in the closed-loop estimate: kind and feature set."""
    return f"calibrated ({row['predictor']}, {row['feature_set']})"


CRITERION_CLOSED_LOOP = "closed loop"
CRITERION_CE = "held-out CE"
CRITERION_INPUT_MODEL = "input model kept"


def choose_candidate(rows: list[dict], scores: dict) -> tuple[dict, str]:
    """The candidate row to ship and the criterion that chose it.

    With a closed-loop estimate (`scores`: `simcheck.score_variants`), the candidate that drove the
    fitted plant best (`simcheck.closed_loop_choice`); without one, or when no candidate was eligible
    there, the best held-out CE."""
    candidates = [r for r in rows if r["candidate"] and np.isfinite(r["ce"])]
    if scores:
        from .simcheck import closed_loop_choice

        name = closed_loop_choice(scores, [candidate_name(r) for r in candidates])
        if name is not None:
            return next(r for r in candidates if candidate_name(r) == name), CRITERION_CLOSED_LOOP
        return max(candidates, key=lambda r: r["ce"]), f"{CRITERION_CE} (no candidate eligible in closed loop)"
    return max(candidates, key=lambda r: r["ce"]), CRITERION_CE


def _keep_input_model(rows: list[dict], scores: dict, criterion: str, input_model: Path | None,
                      valid_s: float = math.inf, best: dict | None = None) -> dict | None:
    """The input model's row when it is eligible in the closed-loop estimate and either no calibrated
    candidate is (CE would ship a model that left the road on the fitted plant: issue 11, with 88-136 s
    of aligned data every candidate did, the linear one CE picks by 6-26 m) or the logs hold less than
    `LEARNED_VALID_S` of aligned data and the chosen candidate's cost is no better than the input
    model's: a model learned from too little driving must beat what the car has on the estimate (on
    issue 11's plant with 3 x 20-25 s drives, kp 0.7, a TDNN stays on the fitted plant's road at 0.51-
    0.68 m, cost 0.20-0.24, where the input model has 0.47-0.49 m, 0.19). None otherwise."""
    score = scores.get("input model")
    if input_model is None or score is None or not score.eligible:
        return None
    if criterion == CRITERION_CLOSED_LOOP:
        chosen = scores.get(candidate_name(best)) if best is not None else None
        if valid_s >= LEARNED_VALID_S or chosen is None or chosen.cost < score.cost:
            return None
    row = next((r for r in rows if r.get("variant") == "input model"), None)
    if row is None:
        row = {"predictor": f"input config's model ({input_model.name})", "feature_set": "—", "features": [],
               "cc": math.nan, "ce": math.nan, "rmse": math.nan, "candidate": False, "variant": "input model",
               "closed_loop": score.to_dict()}
        rows.append(row)
    return row


def _input_model(config_path: Path) -> Path | None:
    """The input config's model file, when it names one that passes the gateway's checks (the baseline
    the calibrated model is compared with); None otherwise."""
    from ..config import load_config

    try:
        model = load_config(config_path).model
    except UserError:
        return None
    return None if model is None else Path(model.path)


def _drop_rate_limited(table, fine) -> tuple[float, dict]:
    """Leave out of τ, training and the actuator fit the rows where the wheel turned at the actuator's
    rate limit (actuator_fit.rate_limited: there θ shows the limit, not the delay), the limit as the
    log shows it (actuator_fit.observed_rate_limit; else the ECU default). Returns the share of the fine
    table's valid rows dropped and the limit used (rad/s, and whether the log showed it)."""
    from .actuator_fit import drop_rows, observed_rate_limit, rate_limited

    limit, seen = observed_rate_limit(fine)
    masked = rate_limited(fine, limit)
    drop_rows(table, fine, masked)
    return drop_rows(fine, fine, masked), {"rad_s": limit, "observed": seen}


def _report_period(decoded) -> float:
    """Median interval of the measured-angle reports (the sampling age behind the identified delay)."""
    intervals = np.concatenate([np.diff(log.series["measured_angle"].t) for log in decoded])
    intervals = intervals[intervals > 0]
    return float(np.median(intervals)) if intervals.size else 0.0

