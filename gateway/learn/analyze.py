"""`dbw-gateway analyze delay|pca`: Fig. 7 / Fig. 6 and Table I from a dataset, beside the paper's numbers."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ..errors import UserError


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser("analyze", help="delay analysis (Fig. 7) and PCA (Table I) of a dataset")
    sub = parser.add_subparsers(dest="analysis", metavar="ANALYSIS")
    delay = sub.add_parser("delay", help="Fig. 7: RMSE vs command shift, tau, delay share; Fig. 6 split")
    delay.add_argument("dataset", help=".npz from `dbw-gateway dataset`")
    delay.add_argument("-o", "--output", required=True, help="output prefix: writes PREFIX.json and PREFIX.png")
    delay.add_argument("--step", type=positive_seconds, default=0.02, help="shift step in s, > 0 (paper: 0.02)")
    delay.add_argument("--max-shift", type=positive_seconds, default=0.40,
                       help="largest shift in s, > 0 (paper: 0.40)")
    delay.add_argument("--threshold", type=positive_seconds, default=0.2,
                       help="straight/curve split |angle| in rad, > 0")
    delay.set_defaults(func=run_delay)
    pca = sub.add_parser("pca", help="Table I: eigenvalues and contribution rates, unscaled and standardised")
    pca.add_argument("dataset", help=".npz from `dbw-gateway dataset`")
    pca.add_argument("-o", "--output", required=True, help="output prefix: writes PREFIX.json, .md and .png")
    pca.add_argument("--threshold", type=share, default=0.99, help="cumulative Cr that selects features, in (0, 1]")
    pca.set_defaults(func=run_pca)
    parser.set_defaults(func=_need_analysis)
    return parser


def positive_seconds(text: str) -> float:
    """A step, shift or threshold: a finite number > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (np.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def share(text: str) -> float:
    value = positive_seconds(text)
    if value > 1:
        raise argparse.ArgumentTypeError(f"must be in (0, 1], got {text}")
    return value


def _need_analysis(args: argparse.Namespace) -> int:
    raise UserError("choose an analysis: `dbw-gateway analyze delay DATASET -o PREFIX` or `analyze pca ...`")


def delay_report(table, step_s: float = 0.02, max_shift_s: float = 0.40, threshold_rad: float = 0.2) -> dict:
    """Every delay figure of the dataset as one JSON-able dict (ours beside the paper's)."""
    from .delay import PAPER_FIG7, default_shifts, pooled_shift_rmse_curve, straight_curve_rmse, xcorr_delay
    from .table import valid_runs

    shifts = default_shifts(step_s, max_shift_s)
    min_rows = int(np.ceil(max_shift_s / table.period_s)) + 3
    runs = valid_runs(table, min_rows)
    if not runs:
        raise UserError(f"dataset has no stretch of valid rows longer than {max_shift_s} s")
    t, u, theta = table["t"], table["command_in"], table["measured_angle"]
    notes = []
    if table.period_s <= step_s + 1e-9:
        hold = "previous"   # the ECU holds each command frame: exact on a fine grid
    else:
        hold = "linear"
        notes.append(f"dataset period {table.period_s} s is coarser than the {step_s} s shift step: the command "
                     f"is interpolated linearly between samples; for the ECU's zero-order hold build the "
                     f"dataset with --period 0.01")
    curve = pooled_shift_rmse_curve([(t[r], u[r], theta[r]) for r in runs], shifts, hold)
    valid = np.asarray(table["valid"], dtype=bool)
    split = straight_curve_rmse(u[valid], theta[valid], threshold_rad)
    longest = max(runs, key=lambda r: r.stop - r.start)
    xcorr = xcorr_delay(u[longest], theta[longest], table.period_s, max_delay_s=max(0.5, max_shift_s))
    return {"ours": {**curve.to_dict(), **{f"split_{k}": v for k, v in split.to_dict().items()}},
            "xcorr": xcorr.to_dict(), "paper": PAPER_FIG7, "period_s": table.period_s, "hold": hold,
            "notes": notes, "runs": len(runs)}


def plot_delay(report: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ours = report["ours"]
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=110)
    shifts = np.array(ours["shifts_s"])
    ax.plot(shifts, ours["rmse"], "o-", label=f"ours: {report.get('dataset_name', 'dataset')}")
    ax.axvline(ours["tau_s"], color="C0", ls=":", lw=1)
    paper = report["paper"]
    ax.plot([0.0, paper["tau_s"]], [paper["rmse_unshifted"], paper["rmse_at_tau"]], "s", color="C3",
            label=f"paper: RMSE(0) {paper['rmse_unshifted']}, RMSE(τ = {paper['tau_s']} s) {paper['rmse_at_tau']}")
    ax.set_xlabel("command shift Δt [s]")
    ax.set_ylabel("RMSE(θ(t), u(t−Δt)) [rad]")
    ax.set_title(f"Fig. 7: τ = {ours['tau_s']:.2f} s, delay share {100 * ours['share_explained']:.1f} % "
                 f"(paper 71.3 %)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run_delay(args: argparse.Namespace) -> int:
    from ..digest import file_sha256
    from .table import AlignedTable

    if args.step > args.max_shift:
        raise UserError(f"--step {args.step} is larger than --max-shift {args.max_shift}")
    table = AlignedTable.load_npz(args.dataset)
    report = delay_report(table, args.step, args.max_shift, args.threshold)
    report["dataset"] = str(args.dataset)
    report["dataset_name"] = Path(args.dataset).name
    report["dataset_sha256"] = file_sha256(args.dataset)
    prefix = Path(args.output)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    prefix.with_suffix(".json").write_text(json.dumps(report, indent=1))
    plot_delay(report, prefix.with_suffix(".png"))
    ours = report["ours"]
    print(f"tau = {ours['tau_s']:.3f} s (paper 0.2), RMSE(0) = {ours['rmse_unshifted']:.4f} rad (paper 0.254), "
          f"RMSE(tau) = {ours['rmse_at_tau']:.4f} rad (paper 0.0713), delay share = "
          f"{100 * ours['share_explained']:.1f} % (paper 71.3 %); straight/curve RMSE = "
          f"{ours['split_rmse_straight']:.4f} / {ours['split_rmse_curve']:.4f} rad (paper 0.0581 / 0.3218); "
          f"xcorr tau = {report['xcorr']['tau_s']:.3f} s, confidence {report['xcorr']['confidence']:.3f}")
    for note in report["notes"]:
        print(f"note: {note}")
    return 0


def pca_matrix(table) -> tuple[np.ndarray, list[str]]:
    """Valid rows × the candidate features of Table I present in the dataset."""
    from .table import CANDIDATE_FEATURES

    features = [f for f in CANDIDATE_FEATURES if f in table.columns]
    if len(features) < 2:
        raise UserError(f"dataset has only {features} of Table I's candidate features; PCA needs two or more")
    valid = np.asarray(table["valid"], dtype=bool)
    matrix = np.column_stack([table[f][valid] for f in features])
    return matrix[np.all(np.isfinite(matrix), axis=1)], features


def plot_pca(unscaled, standardised, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import textwrap

    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), dpi=110)
    for ax, result, title in ((axes[0], unscaled, "unscaled (SI units)"), (axes[1], standardised, "standardised")):
        index = np.arange(len(result.features))
        ax.bar(index, 100 * result.contribution, color="C0")
        ax.plot(index, 100 * np.cumsum(result.contribution), "o-", color="C3", ms=3, label="cumulative")
        # a feature may dominate more than one component: the number tells them apart
        ax.set_xticks(index, [f"{i + 1}: {name}" for i, name in enumerate(result.dominant)], rotation=60,
                      ha="right", fontsize=7)
        ax.set_xlabel("principal component: number and the feature with its largest loading", fontsize=8)
        ax.set_ylabel("contribution rate Cr [%]")
        ax.set_title(textwrap.fill(f"Table I, {title}; selected: {', '.join(result.selected)}", 60), fontsize=8)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def run_pca(args: argparse.Namespace) -> int:
    from ..digest import file_sha256
    from .pca import contribution_rates, markdown_table
    from .table import AlignedTable

    table = AlignedTable.load_npz(args.dataset)
    matrix, features = pca_matrix(table)
    unscaled = contribution_rates(matrix, features, standardised=False, threshold=args.threshold)
    standardised = contribution_rates(matrix, features, standardised=True, threshold=args.threshold)
    prefix = Path(args.output)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    report = {"unscaled": unscaled.to_dict(), "standardised": standardised.to_dict(),
              "not_on_can": table.info.get("not_on_can", []), "dataset": str(args.dataset),
              "dataset_sha256": file_sha256(args.dataset)}
    prefix.with_suffix(".json").write_text(json.dumps(report, indent=1))
    prefix.with_suffix(".md").write_text(markdown_table(unscaled, standardised))
    plot_pca(unscaled, standardised, prefix.with_suffix(".png"))
    print(f"selected (unscaled): {', '.join(unscaled.selected)}; (standardised): {', '.join(standardised.selected)}")
    return 0
