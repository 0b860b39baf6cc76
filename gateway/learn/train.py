"""`dbw-gateway train`: the command line of training (BP / TDNN / NARX / LSTM, linear and trivial
baselines, Table II, Fig. 9, the exported TDNN and baselines).

Inputs (the rule, and the evidence the report carries):
* `--features` (default: the paper's PCA selection measured_angle, torque, speed, plus command_in).
  command_in is added because the target is e(t+τ) = u2(t+τ) − θ(t+τ): θ(t+τ) is mostly the command
  τ ago, i.e. u2(t), which no PCA feature carries; the report's `tdnn_without_command_in` row is the
  ablation that measures it. `--features pca:DATASET_PCA.json` takes the analysis' selection instead.

This module only parses and resolves options into a `TrainSettings` and a horizon, then calls
`training.train_all`; Table II's markdown is `table2`, Fig. 9 `fig9`, the checked exports `shipping`.

`--export-baselines DIR` writes the all-data BP, NARX and LSTM ensembles and the linear model as
DIR/bp.onnx, narx.onnx, lstm.onnx, linear.onnx, each with the gateway's input contract (flat
tap-major x, features the gateway samples: BP the features at 1 tap, NARX the features + error_in =
u2 − θ at every tap, the LSTM and the linear model the TDNN's taps), so the closed-loop evaluation
can put each one in the TDNN's place.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from ..errors import UserError
from .train_settings import DEFAULT_FEATURES, NETWORKS, TABLE2_SIZES, TrainSettings

BASELINES = ("bp", "narx", "lstm")


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser("train", help="train BP/TDNN/NARX/LSTM and baselines, Table II, export to ONNX")
    parser.add_argument("datasets", nargs="+", help=".npz files from `dbw-gateway dataset` (same period)")
    parser.add_argument("-o", "--output", required=True, help="output prefix: PREFIX.json, PREFIX_table2.md, "
                                                              "PREFIX_fig9.png")
    parser.add_argument("--export", help="write the TDNN ensemble to this ONNX file")
    parser.add_argument("--export-baselines", metavar="DIR",
                        help="write the BP, NARX and LSTM ensembles (those in --networks) and the linear "
                             "model to DIR/bp.onnx, narx.onnx, lstm.onnx, linear.onnx")
    parser.add_argument("--features", default=",".join(DEFAULT_FEATURES),
                        help="comma-separated feature columns, or pca:PCA.json (its unscaled selection "
                             "+ command_in)")
    parser.add_argument("--taps", type=int, default=8, help="delay-line taps m")
    parser.add_argument("--tau", default="auto",
                        help="prediction horizon: seconds, a JSON report of `analyze delay` (its tau), or "
                             "'auto' (Fig. 7 minimum of the training data); rounded to a whole number of T")
    parser.add_argument("--test-fraction", type=float, default=0.3,
                        help="share of each valid run held out for the test, in (0, 1) (its last stretch in time)")
    parser.add_argument("--starts", type=int, default=10, help="trainings from random starts per network")
    parser.add_argument("--max-iter", type=int, default=400, help="MLP epochs (adam)")
    parser.add_argument("--lstm-epochs", type=int, default=15, help="LSTM passes over the training set")
    parser.add_argument("--lstm-starts", type=int, help="trainings per LSTM (default: --starts); the LSTM "
                                                         "costs ~50x an MLP on CPU")
    parser.add_argument("--lstm-threads", type=int, default=2, help="torch CPU threads for the LSTM")
    parser.add_argument("--networks", default=",".join(NETWORKS),
                        help="networks to train (the linear and trivial baselines always run)")
    parser.add_argument("--table2-sizes", default=",".join(map(str, TABLE2_SIZES)),
                        help="training-set sizes of Table II (paper: 5989,425); empty to skip Table II")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the training starts (the split is by time)")
    parser.add_argument("--no-progress", action="store_true", help="no tqdm progress bars")
    parser.set_defaults(func=run)
    return parser


def parse_features(text: str) -> tuple[str, ...]:
    """`--features`: a comma list, or pca:REPORT.json (its unscaled selection, command_in first)."""
    if text.startswith("pca:"):
        path = Path(text[4:])
        try:
            selected = json.loads(path.read_text())["unscaled"]["selected"]
        except FileNotFoundError:
            raise UserError(f"{path}: PCA report not found") from None
        except (ValueError, KeyError, TypeError):
            raise UserError(f"{path}: not a report of `dbw-gateway analyze pca`") from None
        return tuple(dict.fromkeys(["command_in", *selected]))
    features = tuple(f.strip() for f in text.split(",") if f.strip())
    if not features:
        raise UserError("--features is empty")
    return features


def _int_list(option: str, text: str) -> tuple[int, ...]:
    try:
        return tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise UserError(f"{option} must be a comma list of whole numbers, got {text!r}") from None


def settings_from_args(args: argparse.Namespace) -> TrainSettings:
    """The CLI's options as a checked `TrainSettings` (one-line errors name the option)."""
    return TrainSettings(features=parse_features(args.features), taps=args.taps, test_fraction=args.test_fraction,
                         starts=args.starts, max_iter=args.max_iter, lstm_epochs=args.lstm_epochs,
                         lstm_starts=args.lstm_starts, lstm_threads=args.lstm_threads,
                         networks=tuple(n.strip() for n in args.networks.split(",") if n.strip()),
                         table2_sizes=_int_list("--table2-sizes", args.table2_sizes or ""), seed=args.seed,
                         progress=not args.no_progress)


def resolve_tau(text: str, table) -> tuple[float, str]:
    """`--tau` → (seconds, where it came from)."""
    from .analyze import delay_report

    if text == "auto":
        return float(delay_report(table)["ours"]["tau_s"]), "Fig. 7 minimum of the training data"
    if text.endswith(".json"):
        try:
            tau_s = float(json.loads(Path(text).read_text())["ours"]["tau_s"])
        except FileNotFoundError:
            raise UserError(f"{text}: delay report not found") from None
        except (ValueError, KeyError, TypeError):
            raise UserError(f"{text}: not a report of `dbw-gateway analyze delay`") from None
        return tau_s, f"Fig. 7 minimum in {text}"
    try:
        tau_s = float(text)
    except ValueError:
        raise UserError(f"--tau must be seconds, a delay report .json or 'auto', got {text!r}") from None
    if not (np.isfinite(tau_s) and tau_s >= 0):
        raise UserError(f"--tau must be >= 0 s, got {tau_s}")
    return tau_s, "--tau"


def run(args: argparse.Namespace) -> int:
    from .fig9 import plot_fig9
    from .shipping import export_network
    from .table2 import table2_markdown
    from .training import LINEAR, datasets_sha256, merge_tables, train_all

    settings = settings_from_args(args)
    table = merge_tables(args.datasets)
    tau_s, tau_source = resolve_tau(args.tau, table)
    tau_steps = int(round(tau_s / table.period_s))
    if args.export and "tdnn" not in settings.networks:
        raise UserError("--export needs 'tdnn' in --networks")
    baselines = [n for n in BASELINES if n in settings.networks]
    begin = time.perf_counter()
    result = train_all(table, settings, tau_steps)
    report = result.report
    report["tau_source"] = tau_source
    report["tau_identified_s"] = tau_s
    report["datasets"] = list(args.datasets)
    report["training_data_sha256"] = datasets_sha256(args.datasets)
    report["total_seconds"] = time.perf_counter() - begin
    prefix = Path(args.output)
    prefix.parent.mkdir(parents=True, exist_ok=True)

    def export(network: str, path: str | Path) -> dict:
        return export_network(network, result.models[network], settings.features, settings.taps, tau_steps,
                              table.period_s, report, result.train_w, result.test_w, path)

    if args.export:
        record = export("tdnn", args.export)
        record["max_abs_diff_vs_sklearn"] = record.pop("max_abs_diff_vs_training_library")
        report["export"] = record
    if args.export_baselines:
        report["baselines"] = {}
        for network in (*baselines, LINEAR):
            record = export(network, Path(args.export_baselines) / f"{network}.onnx")
            report["baselines"][network] = record
            print(f"{network}: {record['path']} ({record['bytes']} bytes, onnxruntime vs training library "
                  f"max |diff| {record['max_abs_diff_vs_training_library']:.2g} rad)")
    prefix.with_name(prefix.name + ".json").write_text(json.dumps(report, indent=1))
    prefix.with_name(prefix.name + "_table2.md").write_text(table2_markdown(report))
    plot_fig9(result.test_w.y, result.predictions, prefix.with_name(prefix.name + "_fig9.png"))
    print(table2_markdown(report))
    return 0
