"""What `calibrate` writes besides the model: the car's gateway.yaml and report.md (with its figures)."""

from __future__ import annotations

import datetime as _dt
import math
import os
from pathlib import Path
from typing import Any

import yaml

from ..errors import UserError
from .actuator_fit import RATE_LIMITED_MARGIN_S

SHADOW = "shadow"


def _shadow_supported() -> bool:
    """Does this gateway's config schema know `compensator.mode` (shadow: compute, log, send u2)?"""
    from ..config import CompensatorConfig

    return "mode" in getattr(CompensatorConfig, "__dataclass_fields__", {})


def _relocated(value: str, source_dir: Path, target_dir: Path) -> str:
    """A path of the input config (relative to its own folder) rewritten relative to the new folder."""
    path = Path(value)
    absolute = path if path.is_absolute() else (source_dir / path).resolve()
    try:
        return os.path.relpath(absolute, target_dir.resolve())
    except ValueError:               # another drive (Windows): keep it absolute
        return str(absolute)


def write_config(source: Path, target: Path, model_path: Path) -> Path:
    """The input config with the new model pinned by sha256 and the compensator in shadow; paths still
    pointing at the same files from the new folder. Comments of the input are not kept (a header
    says where the file came from)."""
    from ..digest import file_sha256

    try:
        data = yaml.safe_load(source.read_text())
    except (OSError, yaml.YAMLError) as exc:
        raise UserError(f"{source}: cannot read the config ({str(exc).splitlines()[0]})") from None
    source_dir, target_dir = source.resolve().parent, target.resolve().parent
    if isinstance(data.get("dbc"), str):
        data["dbc"] = _relocated(data["dbc"], source_dir, target_dir)
    state = data.get("state")
    if isinstance(state, dict) and isinstance(state.get("path"), str):
        state["path"] = _relocated(state["path"], source_dir, target_dir)
    model = data.get("model") if isinstance(data.get("model"), dict) else {}
    model["path"] = os.path.relpath(model_path.resolve(), target_dir)
    model["sha256"] = file_sha256(model_path)
    data["model"] = model
    compensator = data.setdefault("compensator", {})
    if _shadow_supported():
        compensator["mode"] = SHADOW
        compensator.pop("enabled", None)
        mode_note = "compensator.mode: shadow (u1 computed and published, the planner's command sent unchanged)"
    else:
        compensator["enabled"] = False
        mode_note = ("compensator.enabled: false (this gateway version has no shadow mode: pass-through; "
                     "enable after reviewing report.md)")
    header = (f"# Written by `dbw-gateway calibrate` from {source} on "
              f"{_dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()}.\n"
              f"# Model: {model['path']} (sha256 pinned). {mode_note}.\n"
              f"# Review report.md before switching the compensator on.\n")
    target.write_text(header + yaml.safe_dump(data, sort_keys=False, allow_unicode=True))
    return target


def _f(value, digits: int = 3) -> str:
    return "—" if value is None or (isinstance(value, float) and not math.isfinite(value)) else f"{value:.{digits}f}"


def _criterion_line(summary: dict) -> str:
    """Which criterion chose, in words."""
    criterion = summary["criterion"]
    what = f"**{summary['chosen']}** on the {summary.get('chosen_feature_set', '')} feature set"
    if criterion == "closed loop":
        return (f"Chosen: {what}, by the **closed-loop estimate** (the smallest cost on the fitted plant among "
                f"the eligible candidates; held-out CE only reported).")
    if criterion == "input model kept":
        return f"Chosen: {what}, **the input config's model kept**: {summary.get('warning', '')}."
    if summary["closed_loop"] is None:
        return f"Chosen: {what}, by **held-out CE** (the closed-loop estimate was skipped, `--no-sim-check`)."
    return (f"Chosen: {what}, by **held-out CE**: no candidate was eligible in the closed-loop estimate (each "
            f"either failed or left the road (max |e| > 2 m) on a seed, or steered more than 10 % harder than "
            f"pass-through).")


def _model_line(summary: dict) -> str:
    """What model.onnx is: the exported candidate (with its export check) or the input model, copied."""
    export = summary["export"]
    if "kept" in export:
        return f"* `model.onnx`: a copy of the input config's model `{export['kept']}` (no candidate was eligible)."
    return (f"* `model.onnx`: {summary['chosen']} on {', '.join(summary['chosen_features'])}, "
            f"{export['bytes']} bytes, onnxruntime vs training library max |Δ| "
            f"{export['max_abs_diff_vs_training_library']:.2g} rad on {export['check_samples']} windows.")


def write_report(out_dir: Path, summary: dict, pca_unscaled, pca_standardised) -> Path:
    """DIR/report.md with Fig. 7 (DIR/fig7_delay.png), Table I (DIR/table1_pca.png), Table II and the
    closed-loop estimate."""
    from .analyze import plot_delay, plot_pca
    from .pca import markdown_table
    from .table2 import label, table2_markdown

    delay: dict[str, Any] = {**summary["delay"], "dataset_name": "these logs"}
    plot_delay(delay, out_dir / "fig7_delay.png")
    plot_pca(pca_unscaled, pca_standardised, out_dir / "table1_pca.png")
    ours, xcorr = delay["ours"], delay["xcorr"]
    fit = summary["actuator_fit"]
    lines = [f"# Calibration report: {len(summary['logs'])} log(s), {summary['valid_s']:.0f} s of aligned data",
             "", f"Config: `{summary['config']}`; T = {summary['period_s']} s; TDNN starts {summary['starts']}; "
             f"run time {summary['timings']['total_s']:.0f} s.", ""]
    if summary["dropped_roles"]:
        lines += [f"Roles not in every log (left out of Table I): {', '.join(summary['dropped_roles'])}.", ""]
    lines += ["## Fig. 7: the delay", "", "![Fig. 7](fig7_delay.png)", "",
              f"τ at the RMSE minimum: **{ours['tau_s']:.2f} s** (model horizon {summary['tau_s']:.2f} s, whole T); "
              f"RMSE(0) {ours['rmse_unshifted']:.4f} rad, RMSE(τ) {ours['rmse_at_tau']:.4f} rad, delay share "
              f"{100 * ours['share_explained']:.1f} %; cross-correlation {xcorr['tau_s']:.3f} s (peak r "
              f"{xcorr['confidence']:.3f}).", "",
              f"Actuator fitted for the simulator (θ̂ = first-order lag of u(t − d)): dead time in the log "
              f"{fit['dead_time_s']:.2f} s − report sampling age {fit['sampling_age_s']:.3f} s = delay "
              f"**{fit['delay_s']:.3f} s**, lag **{fit['lag_s']:.3f} s**; RMSE(θ − θ̂) {fit['rmse_rad']:.4f} rad "
              f"against {fit['rmse_unmodelled_rad']:.4f} rad unmodelled.", "",
              f"Rows left out where the wheel turned at the actuator's rate limit (within "
              f"{RATE_LIMITED_MARGIN_S:g} s): {100 * summary.get('rate_limited_share', 0.0):.1f} % of the "
              f"aligned data (there θ shows the limit, not the delay); {_rate_limit_line(summary)}.", "",
              "## Table I: PCA of the candidate features", "", "![Table I](table1_pca.png)", "",
              markdown_table(pca_unscaled, pca_standardised).rstrip(), "",
              "Feature sets trained: " + "; ".join(f"{k}: {', '.join(v)}" for k, v in summary["feature_sets"].items())
              + ".", "",
              "## The choice", "", _criterion_line(summary), "",
              "| predictor | features | CC | CE | RMSE [rad] | closed loop: mean max \\|e\\| [m] | "
              "mean RMS sw-rate [rad/s] | cost | eligible | |", "|---|---|---|---|---|---|---|---|---|---|"]
    for row in summary["candidates"]:
        name = row["predictor"]
        closed = row.get("closed_loop") or {}
        lines.append(f"| {label(name) if name in ('tdnn', 'linear', 'current_error', 'command_change') else name} "
                     f"| {', '.join(row['features'])} | {_f(row['cc'])} | {_f(row['ce'])} | {_f(row['rmse'], 4)} | "
                     f"{_f(closed.get('mean_max_abs_lateral_error_m'))} | {_f(closed.get('mean_rms_sw_rate_rad_s'))} | "
                     f"{_f(closed.get('cost'))} | {('yes' if closed['eligible'] else 'no') if closed else '—'} | "
                     f"{'**chosen**' if row.get('chosen') else ''} |")
    scores = summary.get("closed_loop_scores") or {}
    if "original" in scores:
        lines.append(f"| pass-through (closed loop only) | | | | | "
                     f"{_f(scores['original']['mean_max_abs_lateral_error_m'])} | "
                     f"{_f(scores['original']['mean_rms_sw_rate_rad_s'])} | 1.000 | | |")
    lines += ["", "CC, CE and RMSE: the held-out windows of these logs (the input config's model at its own horizon "
              "τ). Closed loop: the simulator's estimate below, means over its seeds; cost = mean over seeds of "
              "(max \\|e\\| / pass-through's + RMS steering-wheel rate / pass-through's) / 2 (pass-through 1); "
              "eligible = completed every seed, on the road (max \\|e\\| ≤ 2 m) on every seed, with an RMS steering-wheel rate at most 10 % above pass-through's.", "",
              "## Table II for this car (default feature set)", "", table2_markdown(summary["train"]).rstrip(), ""]
    lines += ["## Closed-loop estimate in the simulator", ""]
    if summary["closed_loop"] is None:
        lines += ["Skipped (`--no-sim-check`).", ""]
    else:
        from .simcheck import LOOKAHEAD_GAIN_S

        lines += [f"ISO double lane change, 30 km/h, pure pursuit k = {LOOKAHEAD_GAIN_S:g} s (the tuning rule's), "
                  f"the simulator's MKZ with the fitted actuator (delay {fit['delay_s']:.3f} s, lag "
                  f"{fit['lag_s']:.3f} s), tuning seeds {', '.join(map(str, summary['sim_seeds']))}; the input "
                  f"config's gains, g = 1. An estimate, not the evaluation.", "",
                  "| gateway | seed | max \\|e\\| [m] | RMS e [m] | RMS steering-wheel rate [rad/s] | completed |",
                  "|---|---|---|---|---|---|"]
        for row in summary["closed_loop"]:
            lines.append(f"| {row['variant']} | {row['seed']} | {_f(row['max_abs_lateral_error_m'])} | "
                         f"{_f(row['rms_lateral_error_m'])} | {_f(row['rms_sw_rate_rad_s'])} | {row['completed']} |")
        lines.append("")
    lines += ["## Written", "", _model_line(summary),
              "* `gateway.yaml`: the input config, this model pinned by sha256, compensator in shadow (or off where "
              "this version has no shadow mode). Check it with `dbw-gateway check gateway.yaml`.", "",
              "Timings [s]: " + ", ".join(f"{k[:-2]} {v:.1f}" for k, v in summary["timings"].items()) + "."]
    path = out_dir / "report.md"
    path.write_text("\n".join(lines) + "\n")
    (out_dir / "report.json").write_text(_json(summary))
    return path


def _json(summary: dict) -> str:
    import json

    import numpy as np

    def default(value):
        if isinstance(value, np.ndarray):
            return value.tolist()
        if isinstance(value, (np.floating, np.integer)):
            return value.item()
        raise TypeError(type(value).__name__)

    return json.dumps(summary, indent=1, default=default)


def _rate_limit_line(summary: dict) -> str:
    """Which rate limit the left-out rows were measured against, and where it came from."""
    limit = summary.get("rate_limit") or {}
    if not limit:
        return "the ECU default rate limit"
    source = ("where the wheel's rate piles up in the logs" if limit.get("observed") else
              "the ECU default: the logs show no rate pile-up")
    return f"rate limit {math.degrees(limit['rad_s']):.0f} deg/s ({source})"
