"""The paper's case (ISO 3888-1 DLC, 30 km/h, τ = 0.2 s) over the planner family, with the baselines.

Two pairings (issue 10 item 6): the paper's (the lightly damped baseline at the tuning rule's k
against the compensated gateway at the same k) and each side at its own best k (chosen on tuning
seeds by the same objective, smallest max |e|: protocol.FAMILY_SETTINGS). Every compensating
gateway drives the protocol's warm-up first, in the same gateway (warmup.py), so what it learned
online (the gain g) is in place.
"""

from __future__ import annotations

from pathlib import Path

from ..config import GatewayConfig
from . import protocol
from .campaign import run_campaign
from .metrics import improvement_pct
from .report import (
    PAPER_MAX_ERROR_IMPROVEMENT_PCT,
    PAPER_OSCILLATION_IMPROVEMENT_PCT,
    markdown_table,
    plot_pair,
    summarize,
    write_json,
)
from .runner import ORIGINAL, RunOutcome
from .variants import build_variants, default_variants
from .warmup import Warmup

FAMILY_COLUMNS = [
    ("lookahead_gain_s", "planner k [s]", "{:.2f}"),
    ("variant", "gateway", ""),
    ("max_abs_lateral_error_m", "max abs e [m]", "{:.3f}"),
    ("max_abs_lateral_error_m_improvement_pct", "max e improvement [%]", "{:+.1f}"),
    ("rms_sw_rate_rad_s_improvement_pct", "RMS sw-rate improvement [%]", "{:+.1f}"),
    ("rms_sw_rate_lowpass_rad_s_improvement_pct", "RMS sw-rate < 2 Hz improvement [%]", "{:+.1f}"),
    ("sw_rate_reversals", "rate reversals < 2 Hz", "{:.1f}"),
    ("sw_reversal_amplitude_rad_s_improvement_pct", "reversal swing improvement [%]", "{:+.1f}"),
    ("rms_lateral_error_m", "RMS e [m]", "{:.3f}"),
    ("peak_abs_lateral_accel_m_s2", "peak a_lat [m/s²]", "{:.2f}"),
    ("cones_hit", "cones hit", "{:.1f}"),
    ("applied_pct", "u1 applied [% of cycles]", "{:.0f}"),
]


def own_best_settings() -> tuple[float, float | None]:
    """(the original's own best k, the compensated gateway's own best k or None if not recorded)."""
    settings = protocol.FAMILY_SETTINGS["pure_pursuit"]
    return settings["best"], settings.get("compensated")


def pairing(outcomes: list[RunOutcome], variant: str, k_original: float, k_compensated: float) -> dict | None:
    """Per-seed improvements of `variant` at k_compensated against the original at k_original."""
    orig = {o.case.seed: o for o in outcomes if o.variant == ORIGINAL and o.case.lookahead_gain_s == k_original}
    comp = {o.case.seed: o for o in outcomes if o.variant == variant and o.case.lookahead_gain_s == k_compensated}
    seeds = sorted(set(orig) & set(comp))
    if not seeds:
        return None
    out: dict = {"variant": variant, "k_original": k_original, "k_compensated": k_compensated, "seeds": seeds}
    for metric in ("max_abs_lateral_error_m", "rms_sw_rate_rad_s", "rms_sw_rate_lowpass_rad_s"):
        per = [improvement_pct(getattr(orig[s].metrics, metric), getattr(comp[s].metrics, metric)) for s in seeds]
        out[f"{metric}_improvement_pct"] = float(sum(per) / len(per))
        out[f"{metric}_improvement_pct_min"] = float(min(per))
        out[f"{metric}_original"] = float(sum(getattr(orig[s].metrics, metric) for s in seeds) / len(seeds))
        out[f"{metric}_compensated"] = float(sum(getattr(comp[s].metrics, metric) for s in seeds) / len(seeds))
    g = [w["g_final"] for w in (comp[s].warmup for s in seeds) if w]
    out["g_after_warmup"] = float(sum(g) / len(g)) if g else None
    out["applied_share"] = float(sum(comp[s].metrics.applied_share for s in seeds) / len(seeds))
    return out


def run_headline(*, config_path: Path, base: GatewayConfig, out_dir: Path, jobs: int | None, progress: bool,
                 baselines_dir: Path | None, variants: list[str] | None, seeds=None, lookaheads=None,
                 dynamics: str = "st", figures: bool = True, quiet: bool = False,
                 warmup: Warmup | None = None) -> dict:
    out_dir.mkdir(parents=True, exist_ok=True)
    names = variants or default_variants(base, baselines_dir)
    chosen = build_variants(base, names, out_dir, baselines_dir)
    seeds = seeds or protocol.EVALUATION_SEEDS
    k_best_orig, k_best_comp = own_best_settings()
    explicit = lookaheads is not None
    lookaheads = tuple(lookaheads or protocol.LOOKAHEAD_FAMILY_S)
    if not explicit:
        lookaheads += tuple(k for k in (k_best_orig, k_best_comp) if k is not None and k not in lookaheads)
    cases = protocol.headline_cases(lookaheads=lookaheads, seeds=seeds, dynamics=dynamics)
    outcomes = run_campaign(cases, chosen, config_path, jobs=jobs, keep_series=True, progress=progress,
                            desc="headline", warmup=warmup or Warmup())
    summary = summarize(outcomes)
    rows = summary["rows"]
    rule_k = lookaheads[0] if protocol.RULE_LOOKAHEAD_GAIN_S not in lookaheads else protocol.RULE_LOOKAHEAD_GAIN_S
    headline_row = next((r for r in rows if r["variant"] == "tdnn" and r["lookahead_gain_s"] == rule_k), None)
    pairings = {"paper": pairing(outcomes, "tdnn", rule_k, rule_k) if "tdnn" in names else None,
                "own_best": (pairing(outcomes, "tdnn", k_best_orig, k_best_comp)
                             if "tdnn" in names and k_best_comp is not None else None)}
    warm = next((o.warmup for o in outcomes if o.variant == "tdnn" and o.warmup
                 and o.case.lookahead_gain_s == rule_k), None)
    figures_written = []
    if figures and "tdnn" in names:
        seed = seeds[0]
        pick = {o.variant: o for o in outcomes
                if o.case.lookahead_gain_s == rule_k and o.case.seed == seed}
        if ORIGINAL in pick:
            figures_written = [str(p) for p in plot_pair(pick[ORIGINAL], pick["tdnn"], out_dir)]
    data = {
        "protocol": {"scenario": "dlc", "speed_kmh": 30.0, "delay_s": 0.2, "period_s": base.compensator.period_s,
                     "yaw_rate_threshold_deg_s": round(float(base.compensator.yaw_rate_threshold_rad_s)
                                                       * 180 / 3.141592653589793, 6),
                     "gains": {"kp": base.compensator.kp, "ki": base.compensator.ki, "kd": base.compensator.kd},
                     "model": base.model.model_id if base.model else None, "seeds": list(seeds),
                     "lookahead_family_s": list(lookaheads), "rule_lookahead_gain_s": rule_k,
                     "dynamics": dynamics, "warmup": (warmup or Warmup()).__dict__},
        "paper": {"max_error_improvement_pct": PAPER_MAX_ERROR_IMPROVEMENT_PCT,
                  "oscillation_improvement_pct": PAPER_OSCILLATION_IMPROVEMENT_PCT},
        "headline": headline_row,
        "pairings": pairings,
        "own_best_k": {"original": k_best_orig, "compensated": k_best_comp},
        "warmup": warm,
        "rows": rows,
        "runs": [{"case": o.case.__dict__, "variant": o.variant, "metrics": o.metrics.as_dict()} for o in outcomes],
        "figures": figures_written,
    }
    if figures and warm:
        data["warmup_figure"] = str(plot_warmup(warm, out_dir / "warmup_g.png"))
    write_json(out_dir / "metrics.json", data)
    text = render_summary(data)
    (out_dir / "summary.md").write_text(text)
    if not quiet:
        print(text)
    return data


def headline_lines(row: dict | None) -> list[str]:
    if row is None:
        return ["(no tdnn run at the rule's look-ahead)"]
    e = row["max_abs_lateral_error_m_improvement_pct"]
    s = row["rms_sw_rate_rad_s_improvement_pct"]
    lp = row["rms_sw_rate_lowpass_rad_s_improvement_pct"]
    return [
        f"max path-tracking error improvement: {e:+.1f} % (paper {PAPER_MAX_ERROR_IMPROVEMENT_PCT} %), "
        f"worst seed {row['max_abs_lateral_error_m_improvement_pct_min']:+.1f} %",
        f"steering-wheel oscillation (RMS rate) improvement: {s:+.1f} % (paper "
        f"{PAPER_OSCILLATION_IMPROVEMENT_PCT} %), worst seed {row['rms_sw_rate_rad_s_improvement_pct_min']:+.1f} %",
        f"steering-wheel swings (RMS rate below 2 Hz) improvement: {lp:+.1f} %, worst seed "
        f"{row['rms_sw_rate_lowpass_rad_s_improvement_pct_min']:+.1f} %",
    ]


def pairing_lines(pairings: dict) -> list[str]:
    """Both pairings, one line each (max error, RMS rate, RMS rate below 2 Hz, worst seed)."""
    out = []
    names = {"paper": "paper's pairing (both at the rule's k)", "own_best": "each side at its own best k"}
    for key, label in names.items():
        p = pairings.get(key)
        if p is None:
            out.append(f"{label}: not run (no compensated best k recorded in protocol.FAMILY_SETTINGS)")
            continue
        out.append(
            f"{label}: original k = {p['k_original']:g} s vs {p['variant']} k = {p['k_compensated']:g} s: "
            f"max error {p['max_abs_lateral_error_m_original']:.3f} → {p['max_abs_lateral_error_m_compensated']:.3f} m "
            f"({p['max_abs_lateral_error_m_improvement_pct']:+.1f} %, worst seed "
            f"{p['max_abs_lateral_error_m_improvement_pct_min']:+.1f} %), RMS steering-wheel rate "
            f"{p['rms_sw_rate_rad_s_improvement_pct']:+.1f} % (worst seed {p['rms_sw_rate_rad_s_improvement_pct_min']:+.1f} %), "
            f"below 2 Hz {p['rms_sw_rate_lowpass_rad_s_improvement_pct']:+.1f} %; u1 applied in "
            f"{100 * p['applied_share']:.0f} % of cycles"
            + ("" if p["g_after_warmup"] is None else f", g after the warm-up {p['g_after_warmup']:.2f}"))
    return out


def render_summary(data: dict) -> str:
    p = data["protocol"]
    # an inactive gateway (u1 held at 0) reads as +0.0: the table says so (copies: `data` is not changed)
    rows = sorted(({**r, "applied_pct": 100.0 * r.get("applied_share", 0.0)} if r["variant"] != ORIGINAL else r
                   for r in data["rows"]),
                  key=lambda r: (r["lookahead_gain_s"], r["variant"] != ORIGINAL, r["variant"]))
    rule_rows = [r for r in rows if r["lookahead_gain_s"] == p["rule_lookahead_gain_s"]]
    family_rows = [r for r in rows if r["variant"] in (ORIGINAL, "tdnn")]
    # with only the original and the TDNN (the demo), the rule's rows are already in the family table
    other_gateways = any(r["variant"] not in (ORIGINAL, "tdnn") for r in rule_rows)
    lines = [
        "# Closed-loop evaluation: ISO 3888-1 double lane change",
        "",
        f"200 m course, 30 km/h, T = {p['period_s']} s, w0 = {p['yaw_rate_threshold_deg_s']:g} deg/s, "
        f"τ = {p['delay_s']} s, dynamics {p['dynamics']}, model {p['model']}, gains {p['gains']}, "
        f"evaluation seeds {p['seeds']} (means over seeds).",
        "",
        f"## Headline (planner look-ahead k = {p['rule_lookahead_gain_s']} s, the tuning rule's)",
        "",
        *[f"- {line}" for line in headline_lines(data["headline"])],
        "",
        "## Both pairings (TDNN; own best k chosen on tuning seeds by max error: `evaluate settings`)",
        "",
        *[f"- {line}" for line in pairing_lines(data.get("pairings", {}))],
        "",
        f"Every compensated run follows a warm-up drive in the same gateway ({_warmup_text(data)}).",
        "",
        *(["## All gateways at the rule's look-ahead", "", markdown_table(rule_rows, FAMILY_COLUMNS), ""]
          if other_gateways else []),
        "## Planner family, from lightly to well damped (original vs TDNN)",
        "",
        markdown_table(family_rows, FAMILY_COLUMNS),
        "",
    ]
    if data.get("warmup_figure"):
        lines += ["## Gain g over the warm-up", "", f"![g]({Path(data['warmup_figure']).name})", ""]
    if data["figures"]:
        lines += ["## Figures", ""] + [f"![{Path(f).stem}]({Path(f).name})" for f in data["figures"]] + [""]
    return "\n".join(lines)




def _warmup_text(data: dict) -> str:
    w = data.get("warmup")
    if not w:
        return "no warm-up record"
    return (f"{w['duration_s']:.0f} s on road {data['protocol']['warmup']['road_seed']}; g after it "
            f"{w['g_final']:.2f}: {w['g_reason']}")


def plot_warmup(warmup: dict, path: Path) -> Path:
    """g over the warm-up drive (what the gain adaptation learned before the evaluation run)."""
    from .report import _plt, _save

    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 3.2))
    t0 = warmup["t"][0] if warmup["t"] else 0.0
    ax.plot([t - t0 for t in warmup["t"]], warmup["g"], color="tab:blue", lw=1.5)
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("warm-up time [s]")
    ax.set_ylabel("gain g")
    note = "" if warmup.get("adaptation_present") else " (no gain adaptation in this gateway: g = 1)"
    ax.set_title(f"Gain g over the warm-up drive; final g = {warmup['g_final']:.2f}{note}")
    ax.grid(alpha=0.3)
    return _save(fig, path)
