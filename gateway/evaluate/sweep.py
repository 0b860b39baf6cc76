"""Robustness sweep: speeds × delays × dynamics × scenarios × seeds, original vs compensated."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..config import GatewayConfig
from . import protocol
from .campaign import run_campaign
from .report import markdown_table, summarize, write_report
from .runner import ORIGINAL, Case
from .variants import build_variants, default_variants
from .verdict import DIVERGED_MAX_ERROR_M, RATE_WORSE_PCT, row_verdict
from .warmup import Warmup


def lookahead_for(speed_kmh: float) -> float:
    """The planner tuning rule's look-ahead gain at this speed (protocol.RULE_LOOKAHEAD_BY_SPEED)."""
    table = protocol.RULE_LOOKAHEAD_BY_SPEED
    if speed_kmh in table:
        return table[speed_kmh]
    speeds = sorted(table)
    return float(np.interp(speed_kmh, speeds, [table[s] for s in speeds]))


VERDICT_RULE = (f"Verdicts (gateway/evaluate/verdict.py): diverged = left the road (max e > "
                f"{DIVERGED_MAX_ERROR_M:g} m) or did not complete; worse = max e more than "
                f"{protocol.MATERIALLY_WORSE_PCT:g} % or raw RMS steering-wheel rate more than {RATE_WORSE_PCT:g} % "
                f"above the original; inactive = u1 applied in under 10 % of the cycles (counted apart); "
                f"better = max e more than {protocol.MATERIALLY_WORSE_PCT:g} % below; else same.")


def sweep_cases(speeds, delays, dynamics, scenarios, seeds) -> list[Case]:
    return [Case(scenario=sc, speed_kmh=v, delay_s=d, dynamics=dyn, seed=seed, lookahead_gain_s=lookahead_for(v))
            for sc in scenarios for v in speeds for d in delays for dyn in dynamics for seed in seeds]


def classify(row: dict, base_row: dict | None) -> str:
    """The honest verdict of a seed-mean row (gateway/evaluate/verdict.py)."""
    return row_verdict(row, base_row)


def judge(rows: list[dict], key) -> tuple[dict, list[dict]]:
    """({key: original row}, compensated rows with base_max_e, passthrough_share and verdict, sorted)."""
    originals = {key(r): r for r in rows if r["variant"] == ORIGINAL}
    table = []
    for row in rows:
        if row["variant"] == ORIGINAL:
            continue
        base_row = originals.get(key(row))
        row["base_max_e"] = base_row["max_abs_lateral_error_m"] if base_row else None
        total = sum(row["mode_time_s"].values())
        row["passthrough_share"] = 100.0 * row["mode_time_s"].get("passthrough", 0.0) / total if total else 0.0
        row["applied_pct"] = 100.0 * row.get("applied_share", 0.0)
        row["verdict"] = classify(row, base_row)
        table.append(row)
    table.sort(key=lambda r: (*key(r), r["variant"]))
    return originals, table


COLUMNS = [
    ("scenario", "scenario", ""),
    ("speed_kmh", "km/h", "{:g}"),
    ("delay_s", "τ [s]", "{:g}"),
    ("dynamics", "model", ""),
    ("variant", "gateway", ""),
    ("base_max_e", "original max e [m]", "{:.3f}"),
    ("max_abs_lateral_error_m", "max e [m]", "{:.3f}"),
    ("max_abs_lateral_error_m_improvement_of_mean_pct", "max e [%]", "{:+.1f}"),
    ("rms_sw_rate_rad_s_improvement_of_mean_pct", "RMS sw-rate [%]", "{:+.1f}"),
    ("passthrough_share", "pass-through [%]", "{:.0f}"),
    ("applied_pct", "u1 applied [% of cycles]", "{:.0f}"),
    ("verdict", "verdict", ""),
]


VERDICT_COLOURS = {"better": "#2a9d4b", "same": "#bbbbbb", "worse": "#d1492e", "inactive": "#ffffff",
                   "diverged": "#6b2e91", "baseline diverged": "#333333"}


def plot_sweep(table: list[dict], path: Path, variant: str = "tdnn") -> Path:
    """One panel per scenario × dynamics: speed (x) × delay (y), each cell the max-error improvement of
    the seed mean, coloured by its verdict. An inactive cell is white: the gateway stayed out (the speed
    band or the adaptation held u1 at 0), which is not a success."""
    from .report import _plt

    rows = [r for r in table if r["variant"] == variant]
    scenarios = sorted({r["scenario"] for r in rows}) or [""]
    dynamics = sorted({r["dynamics"] for r in rows}) or [""]
    speeds = sorted({r["speed_kmh"] for r in rows})
    delays = sorted({r["delay_s"] for r in rows})
    plt = _plt()
    fig, axes = plt.subplots(len(dynamics), len(scenarios), figsize=(3.2 * len(scenarios) + 0.6,
                                                                     2.9 * len(dynamics) + 0.9), squeeze=False)
    for ax, (dyn, scenario) in zip(axes.flat, [(d, sc) for d in dynamics for sc in scenarios], strict=True):
        cells = {(r["speed_kmh"], r["delay_s"]): r for r in rows if (r["scenario"], r["dynamics"]) == (scenario, dyn)}
        for i, v in enumerate(speeds):
            for j, d in enumerate(delays):
                row = cells.get((v, d))
                if row is None:
                    continue
                verdict = str(row["verdict"]).lower()
                ax.add_patch(plt.Rectangle((i - 0.5, j - 0.5), 1, 1, edgecolor="0.4", lw=0.6,
                                           facecolor=VERDICT_COLOURS.get(verdict, "#eeeeee")))
                label = ("off" if verdict == "inactive"
                         else f"{round(row['max_abs_lateral_error_m_improvement_of_mean_pct']) + 0:+d}")
                ax.text(i, j, label, ha="center", va="center", fontsize=8,
                        color="white" if verdict in ("diverged", "baseline diverged") else "black")
        ax.set_xlim(-0.5, len(speeds) - 0.5)
        ax.set_ylim(-0.5, len(delays) - 0.5)
        ax.set_xticks(range(len(speeds)), [f"{v:g}" for v in speeds])
        ax.set_yticks(range(len(delays)), [f"{d:g}" for d in delays])
        ax.set_xlabel("speed [km/h]")
        ax.set_ylabel("actuator delay τ [s]")
        ax.set_title(f"{scenario}, vehicle model {dyn}", fontsize=10)
    handles = [plt.Rectangle((0, 0), 1, 1, facecolor=c, edgecolor="0.4") for c in VERDICT_COLOURS.values()]
    fig.legend(handles, list(VERDICT_COLOURS), loc="lower center", ncol=len(VERDICT_COLOURS), fontsize=8,
               frameon=False)
    fig.suptitle(f"Sweep: max-error improvement of {variant} vs original [%] (off = inactive)", fontsize=11)
    fig.tight_layout(rect=(0, 0.06, 1, 0.95))     # room for the legend below and the title above
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_sweep(*, config_path: Path, base: GatewayConfig, out_dir: Path, jobs: int | None, progress: bool,
              baselines_dir: Path | None, variants: list[str] | None, seeds=None, speeds=None, delays=None,
              dynamics=None, scenarios=None, quiet: bool = False, figures: bool = True,
              warmup: Warmup | None = None) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    names = variants or default_variants(base, baselines_dir)
    chosen = build_variants(base, names, out_dir, baselines_dir)
    cases = sweep_cases(speeds or protocol.SWEEP_SPEEDS_KMH, delays or protocol.SWEEP_DELAYS_S,
                        dynamics or protocol.SWEEP_DYNAMICS, scenarios or protocol.SWEEP_SCENARIOS,
                        seeds or protocol.SWEEP_SEEDS)
    # every compensated run after the protocol's warm-up in the same gateway (warmup.py), as on a car
    outcomes = run_campaign(cases, chosen, config_path, jobs=jobs, keep_series=False, progress=progress,
                            desc="sweep", warmup=warmup or Warmup())
    rows = summarize(outcomes)["rows"]
    originals, table = judge(rows, lambda r: (r["scenario"], r["speed_kmh"], r["delay_s"], r["dynamics"]))
    counts: dict[str, dict[str, int]] = {}
    for row in table:
        counts.setdefault(row["variant"], {}).setdefault(row["verdict"], 0)
        counts[row["variant"]][row["verdict"]] += 1
    data: dict[str, Any] = {"protocol": {"speeds_kmh": list(speeds or protocol.SWEEP_SPEEDS_KMH),
                         "delays_s": list(delays or protocol.SWEEP_DELAYS_S),
                         "dynamics": list(dynamics or protocol.SWEEP_DYNAMICS),
                         "scenarios": list(scenarios or protocol.SWEEP_SCENARIOS),
                         "seeds": list(seeds or protocol.SWEEP_SEEDS),
                         "lookahead_by_speed": {str(v): lookahead_for(v) for v in (speeds or protocol.SWEEP_SPEEDS_KMH)},
                         "materially_worse_pct": protocol.MATERIALLY_WORSE_PCT,
                         "rate_worse_pct": RATE_WORSE_PCT,
                         "diverged_max_error_m": DIVERGED_MAX_ERROR_M},
            "verdicts": counts, "rows": table, "originals": list(originals.values())}
    figure = (plot_sweep(table, out_dir / "sweep.png") if figures and any(r["variant"] == "tdnn" for r in table)
              else None)
    data["figure"] = str(figure) if figure else None
    text = "\n".join([
        "# Robustness sweep", "",
        f"Seeds {data['protocol']['seeds']}, means over seeds; improvement of the seed-mean vs original. "
        f"{VERDICT_RULE} Planner look-ahead per "
        f"speed from the tuning rule: {data['protocol']['lookahead_by_speed']}.", "",
        "Verdicts: " + "; ".join(f"{v}: " + ", ".join(f"{k} {n}" for k, n in sorted(c.items()))
                                 for v, c in counts.items()), "",
        *([f"![sweep]({figure.name})", ""] if figure else []),
        markdown_table(table, COLUMNS), ""])
    write_report(out_dir, "sweep.json", data, text, quiet)
    return data
