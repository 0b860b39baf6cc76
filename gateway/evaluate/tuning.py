"""`dbw-gateway evaluate tune`: the documented tuning, on tuning seeds only.

1. Planner rule: at each speed, the smallest look-ahead gain k on the grid with the fewest cones hit
   (mean over tuning seeds) on the DLC with the real 0.2 s delay, gateway in pass-through.
2. Compensator gains at 30 km/h with the rule's k: the grid point with the best mean of the max-error
   and RMS steering-rate improvements on the DLC, among those that make no guard scenario (straight,
   U-turn) worse by more than protocol.MATERIALLY_WORSE_PCT in max error or in RMS steering rate.
   The gains are tuned at the full correction (gain adaptation off, g = 1): they say what u1 is, and
   the adaptation then chooses how much of it a car and planner get. `--stage gains` runs this step
   alone at the rule's look-ahead (protocol.RULE_LOOKAHEAD_GAIN_S).
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np

from ..config import GatewayConfig
from . import protocol
from .campaign import run_campaign
from .report import summarize, write_json
from .runner import ORIGINAL, Case, Variant

# The first release's grid was kp 0.25/0.5/0.6/0.75/1, ki 0/0.5/1/3, kd 0/0.01/0.03 (reports/tune):
# kp 0.25, ki 3 and kd 0.03 were never within 3 points of the best; 0.7 and 0.8 fill the gap at the top.
KP_GRID = (0.5, 0.6, 0.7, 0.75, 0.8, 1.0)
KI_GRID = (0.0, 0.5, 1.0)
KD_GRID = (0.0, 0.01)
GUARD_SCENARIOS = ("straight", "uturn")
# Speed gain schedules tried, km/h: fade-in only, then fade-outs from the widest to the narrowest band.
SCHEDULE_CANDIDATES_KMH = ((15.0, 25.0), (15.0, 25.0, 40.0, 50.0), (15.0, 25.0, 35.0, 45.0),
                           (15.0, 25.0, 30.0, 40.0))
SCHEDULE_SCENARIOS = ("dlc", "slopes", "uturn")
SCHEDULE_SPEEDS = ((30.0, 0.30), (45.0, 0.70))      # (km/h, the planner rule's k there)
SCHEDULE_DELAYS_S = (0.2, 0.3)
# |dv/dt| bands tried after the speed band, m/s² (a_full, a_off), from none to the most restrictive.
ACCEL_SCHEDULE_CANDIDATES_M_S2 = (None, (2.0, 3.0), (1.5, 2.5), (1.0, 2.0), (0.5, 1.5))
ACCEL_SCHEDULE_MARGIN_PCT = 2.5


def tune_planner(config_path: Path, seeds, jobs, progress) -> dict[float, dict]:
    cases = [Case(scenario="dlc", speed_kmh=v, seed=s, lookahead_gain_s=k)
             for v in protocol.SWEEP_SPEEDS_KMH for k in protocol.LOOKAHEAD_GRID_S for s in seeds]
    outs = run_campaign(cases, [Variant(ORIGINAL)], config_path, jobs=jobs, progress=progress, desc="planner")
    table: dict[float, dict] = {}
    for v in protocol.SWEEP_SPEEDS_KMH:
        rows = []
        for k in protocol.LOOKAHEAD_GRID_S:
            runs = [o for o in outs if o.case.speed_kmh == v and o.case.lookahead_gain_s == k]
            rows.append({"k": k, "cones": float(np.mean([o.metrics.cones_hit for o in runs])),
                         "max_e": float(np.mean([o.metrics.max_abs_lateral_error_m for o in runs]))})
        fewest = min(r["cones"] for r in rows)
        chosen = next(r["k"] for r in rows if r["cones"] == fewest)
        table[v] = {"chosen_k": chosen, "grid": rows}
    return table


def tune_gains(config_path: Path, base: GatewayConfig, k: float, seeds, jobs, progress) -> dict:
    if base.model is None:
        return {}
    combos = list(itertools.product(KP_GRID, KI_GRID, KD_GRID))
    variants = [Variant(ORIGINAL)] + [Variant(f"kp={kp} ki={ki} kd={kd}", base.model.path, kp=kp, ki=ki, kd=kd,
                                              full_gain=True)
                                      for kp, ki, kd in combos]
    cases = [Case(scenario="dlc", speed_kmh=30.0, seed=s, lookahead_gain_s=k) for s in seeds]
    cases += [Case(scenario=sc, seed=s, lookahead_gain_s=k) for sc in GUARD_SCENARIOS for s in seeds[:3]]
    outs = run_campaign(cases, variants, config_path, jobs=jobs, progress=progress, desc="gains")
    rows = summarize(outs)["rows"]
    results = []
    for kp, ki, kd in combos:
        name = f"kp={kp} ki={ki} kd={kd}"
        mine = {r["scenario"]: r for r in rows if r["variant"] == name}
        dlc = mine["dlc"]
        guard_worst = min(mine[sc]["max_abs_lateral_error_m_improvement_of_mean_pct"] for sc in GUARD_SCENARIOS)
        guard_rate_worst = min(mine[sc]["rms_sw_rate_rad_s_improvement_of_mean_pct"] for sc in GUARD_SCENARIOS)
        score = 0.5 * (dlc["max_abs_lateral_error_m_improvement_pct"] + dlc["rms_sw_rate_rad_s_improvement_pct"])
        results.append({"kp": kp, "ki": ki, "kd": kd, "score": score,
                        "dlc_max_e_pct": dlc["max_abs_lateral_error_m_improvement_pct"],
                        "dlc_rms_rate_pct": dlc["rms_sw_rate_rad_s_improvement_pct"],
                        "guard_worst_max_e_pct": guard_worst,
                        "guard_worst_rms_rate_pct": guard_rate_worst,
                        "admissible": min(guard_worst, guard_rate_worst) >= -protocol.MATERIALLY_WORSE_PCT})
    results.sort(key=lambda r: (not r["admissible"], -r["score"]))
    return {"lookahead_gain_s": k, "seeds": list(seeds), "grid": results, "chosen": results[0]}


def _run_schedules(cases, candidates, config_path: Path, model_path, jobs, progress, desc) -> dict:
    """{candidate: {(scenario, km/h, tau, dynamics): (original max e, compensated max e) per seed}}."""
    variants = [Variant(ORIGINAL)] + [Variant(f"schedule {i}", model_path, compensator_overrides=cand)
                                      for i, cand in enumerate(candidates)]
    outs = run_campaign(cases, variants, config_path, jobs=jobs or 2, progress=progress, desc=desc)
    original = {o.case: o.metrics for o in outs if o.variant == ORIGINAL}
    by_name = {v.name: cand for v, cand in zip(variants[1:], candidates, strict=True)}
    table: dict = {cand: {} for cand in candidates}
    for o in outs:
        if o.variant != ORIGINAL:
            key = (o.case.scenario, o.case.speed_kmh, o.case.delay_s, o.case.dynamics)
            table[by_name[o.variant]].setdefault(key, []).append(
                (original[o.case].max_abs_lateral_error_m, o.metrics.max_abs_lateral_error_m))
    return table


def _improvement_of_mean(pairs) -> float:
    base = float(np.mean([a for a, _ in pairs]))
    return 100.0 * (base - float(np.mean([b for _, b in pairs]))) / base


def tune_schedule(config_path: Path, base: GatewayConfig, seeds, jobs, progress=False) -> dict:
    """The widest speed band whose compensation makes no case worse by more than 5 % in max error.

    Run without the speed-change schedule (it is chosen after this, for the band chosen here).
    """
    if base.model is None:
        return {}
    cases = [Case(scenario=sc, speed_kmh=v, seed=s, lookahead_gain_s=k, delay_s=tau)
             for sc in SCHEDULE_SCENARIOS for v, k in SCHEDULE_SPEEDS for s in seeds[:3] for tau in SCHEDULE_DELAYS_S]
    candidates = [(("gain_schedule_m_s", tuple(v / 3.6 for v in sch)), ("gain_schedule_accel_m_s2", None))
                  for sch in SCHEDULE_CANDIDATES_KMH]
    results = _run_schedules(cases, candidates, config_path, base.model.path, jobs, progress, "speed band")
    table: list[dict[str, Any]] = []
    for sch, cand in zip(SCHEDULE_CANDIDATES_KMH, candidates, strict=True):
        rows = {f"{k[0]} {k[1]:g} km/h tau={k[2]:g}": _improvement_of_mean(v) for k, v in results[cand].items()}
        table.append({"schedule_kmh": list(sch), "max_e_improvement_pct": rows, "worst_pct": min(rows.values())})
    admissible = [r for r in table if r["worst_pct"] >= -protocol.MATERIALLY_WORSE_PCT]
    return {"seeds": list(seeds[:3]), "candidates": table, "chosen": admissible[0] if admissible else None}


def tune_accel_schedule(config_path: Path, base: GatewayConfig, speed_band_kmh, seeds, jobs, progress) -> dict:
    """The least restrictive |dv/dt| band that keeps every sweep case within ACCEL_SCHEDULE_MARGIN_PCT.

    Over the whole sweep grid (protocol.SWEEP_*, the planner rule's k per speed) on tuning seeds; cases
    whose baseline diverges are left out, as in the sweep. The margin is half the 5 % of the issue's
    rule: the evaluation seeds differ from the tuning seeds in noise, and the first schedule, chosen
    at the 5 % edge, came out about 4 % further down on them.
    """
    from .sweep import DIVERGED_MAX_ERROR_M, sweep_cases

    if base.model is None or speed_band_kmh is None:
        return {}
    speed = ("gain_schedule_m_s", tuple(v / 3.6 for v in speed_band_kmh))
    candidates = [(speed, ("gain_schedule_accel_m_s2", None if band is None else tuple(band)))
                  for band in ACCEL_SCHEDULE_CANDIDATES_M_S2]
    cases = sweep_cases(protocol.SWEEP_SPEEDS_KMH, protocol.SWEEP_DELAYS_S, protocol.SWEEP_DYNAMICS,
                        protocol.SWEEP_SCENARIOS, seeds[:3])
    results = _run_schedules(cases, candidates, config_path, base.model.path, jobs, progress, "accel band")
    table: list[dict[str, Any]] = []
    for band, cand in zip(ACCEL_SCHEDULE_CANDIDATES_M_S2, candidates, strict=True):
        rows: dict[str, float] = {}
        for key, pairs in results[cand].items():
            if np.mean([a for a, _ in pairs]) > DIVERGED_MAX_ERROR_M:
                continue
            rows[f"{key[0]} {key[1]:g} km/h tau={key[2]:g} {key[3]}"] = _improvement_of_mean(pairs)
        worst = min(rows, key=lambda name: rows[name])
        dlc = rows.get("dlc 30 km/h tau=0.2 st")
        table.append({"accel_band_m_s2": None if band is None else list(band), "worst_case": worst,
                      "worst_pct": rows[worst], "dlc_30_pct": dlc,
                      "worse_than_5pct": sorted(k for k, v in rows.items() if v < -protocol.MATERIALLY_WORSE_PCT),
                      "max_e_improvement_pct": rows})
    admissible = [r for r in table if r["worst_pct"] >= -ACCEL_SCHEDULE_MARGIN_PCT]
    return {"seeds": list(seeds[:3]), "speed_band_kmh": list(speed_band_kmh), "margin_pct": ACCEL_SCHEDULE_MARGIN_PCT,
            "candidates": table, "chosen": admissible[0] if admissible else None}


def run_tuning(*, config_path: Path, base: GatewayConfig, out_dir: Path, jobs: int | None, progress: bool,
               baselines_dir: Path | None, variants: list[str] | None, seeds=None, quiet: bool = False,
               stage: str = "all") -> dict:
    del baselines_dir, variants
    seeds = seeds or protocol.TUNING_SEEDS
    overlap = set(seeds) & set(protocol.EVALUATION_SEEDS)
    if overlap:
        from ..errors import UserError

        raise UserError(f"--seeds: {sorted(overlap)} are evaluation seeds; tuning must not see them")
    out_dir.mkdir(parents=True, exist_ok=True)
    if stage == "gains":
        return _run_gains_stage(config_path, base, out_dir, seeds, jobs, progress, quiet)
    planner = tune_planner(config_path, seeds, jobs, progress)
    k30 = planner[30.0]["chosen_k"]
    gains = tune_gains(config_path, base, k30, seeds, jobs, progress)
    schedule = tune_schedule(config_path, base, seeds, jobs, progress)
    band = schedule["chosen"]["schedule_kmh"] if schedule and schedule["chosen"] else None
    accel = tune_accel_schedule(config_path, base, band, seeds, jobs, progress)
    data = {"seeds": list(seeds), "planner": {str(v): p for v, p in planner.items()}, "gains": gains,
            "schedule": schedule, "accel_schedule": accel}
    write_json(out_dir / "tuning.json", data)
    lines = ["# Tuning (tuning seeds only)", "", "## Planner look-ahead rule", "",
             "| speed [km/h] | chosen k [s] | grid: k → mean cones hit / mean max e [m] |", "| --- | --- | --- |"]
    for v, p in planner.items():
        grid = ", ".join(f"{r['k']:g}→{r['cones']:.1f}/{r['max_e']:.2f}" for r in p["grid"])
        lines.append(f"| {v:g} | {p['chosen_k']:g} | {grid} |")
    if gains:
        lines += _gains_lines(gains)
    if schedule:
        lines += ["", "## Speed gain schedule (seeds " + ", ".join(map(str, schedule["seeds"])) + ")", "",
                  "Max-error improvement [%] of the seed-mean per case; chosen: the first (widest) schedule "
                  "whose worst case is not worse than -5 %: "
                  f"{schedule['chosen']['schedule_kmh'] if schedule['chosen'] else 'none'} km/h.", ""]
        cases = list(schedule["candidates"][0]["max_e_improvement_pct"])
        lines += ["| schedule [km/h] | " + " | ".join(cases) + " | worst |",
                  "| --- | " + " | ".join("---" for _ in cases) + " | --- |"]
        for r in schedule["candidates"]:
            lines.append(f"| {r['schedule_kmh']} | " + " | ".join(f"{r['max_e_improvement_pct'][c]:+.1f}" for c in cases)
                         + f" | {r['worst_pct']:+.1f} |")
    if accel:
        chosen = accel["chosen"]["accel_band_m_s2"] if accel["chosen"] else "none admissible"
        lines += ["", "## Speed-change gain schedule (seeds " + ", ".join(map(str, accel["seeds"])) + ")", "",
                  f"The whole sweep grid (96 cases, planner rule's k per speed) with the speed band "
                  f"{accel['speed_band_kmh']} km/h; max-error improvement of the seed-mean, baseline-diverged "
                  f"cases left out. Chosen: the least restrictive |dv/dt| band whose worst case is not worse "
                  f"than -{accel['margin_pct']:g} %: {chosen} m/s².", "",
                  "| \\|dv/dt\\| band [m/s²] | DLC 30 km/h τ 0.2 st [%] | worst case | worst [%] | cases worse than -5 % |",
                  "| --- | --- | --- | --- | --- |"]
        for r in accel["candidates"]:
            worse = ", ".join(r["worse_than_5pct"]) or "none"
            lines.append(f"| {r['accel_band_m_s2'] or 'none'} | {r['dlc_30_pct']:+.1f} | {r['worst_case']} | "
                         f"{r['worst_pct']:+.1f} | {worse} |")
    text = "\n".join(lines) + "\n"
    (out_dir / "summary.md").write_text(text)
    if not quiet:
        print(text)
    return data


def _gains_lines(gains: dict) -> list[str]:
    """The gains section of summary.md: the choice and the whole grid, best first."""
    c = gains["chosen"]
    lines = ["", f"## Compensator gains (DLC 30 km/h, k = {gains['lookahead_gain_s']:g}, full correction g = 1)", "",
             f"Chosen: kp = {c['kp']}, ki = {c['ki']}, kd = {c['kd']} (DLC max e {c['dlc_max_e_pct']:+.1f} %, "
             f"RMS rate {c['dlc_rms_rate_pct']:+.1f} %, worst guard {c['guard_worst_max_e_pct']:+.1f} %)", "",
             "| kp | ki | kd | DLC max e [%] | DLC RMS rate [%] | worst guard max e [%] | worst guard RMS rate [%] "
             "| admissible |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in gains["grid"]:
        lines.append(f"| {r['kp']} | {r['ki']} | {r['kd']} | {r['dlc_max_e_pct']:+.1f} | "
                     f"{r['dlc_rms_rate_pct']:+.1f} | {r['guard_worst_max_e_pct']:+.1f} | "
                     f"{r['guard_worst_rms_rate_pct']:+.1f} | {r['admissible']} |")
    return lines


def _run_gains_stage(config_path: Path, base: GatewayConfig, out_dir: Path, seeds, jobs, progress,
                     quiet: bool) -> dict:
    """`--stage gains`: the gains alone at the rule's look-ahead (the planner rule is `evaluate settings`')."""
    gains = tune_gains(config_path, base, protocol.RULE_LOOKAHEAD_GAIN_S, seeds, jobs, progress)
    data = {"seeds": list(seeds), "stage": "gains", "gains": gains}
    write_json(out_dir / "tuning.json", data)
    lines = ["# Tuning: compensator gains (tuning seeds " + ", ".join(map(str, seeds)) + ")", "",
             f"Admissible: no guard scenario ({', '.join(GUARD_SCENARIOS)}; seeds {', '.join(map(str, seeds[:3]))}) "
             f"worse by more than {protocol.MATERIALLY_WORSE_PCT:g} % in max error or RMS steering-wheel rate; "
             "chosen: the admissible point with the best mean of the DLC's two improvements."]
    lines += _gains_lines(gains) if gains else ["", "No model in the config: nothing to tune."]
    text = "\n".join(lines) + "\n"
    (out_dir / "summary.md").write_text(text)
    if not quiet:
        print(text)
    return data
