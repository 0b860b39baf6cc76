"""`dbw-gateway evaluate family`: the gateway on a family of cars, actuators, planners, rates and delays.

See family_design.py for which cases, family_gateways.py for the gateways, warmup.py for the warm-up
drive before every compensated run and verdict.py for the verdicts. Every compensated run is
compared with the pass-through run of the same case (same seed, same plant); each planner is run
twice, publishing its own lateral error on CAN and not.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from ..config import GatewayConfig
from ..errors import UserError
from . import family_design as design
from . import protocol
from .campaign import Task, map_calls, run_tasks
from .family_gateways import (
    CalibrationTask,
    calibrate_plant,
    lateral_error_supported,
    write_vehicle_config,
)
from .metrics import improvement_pct
from .report import (
    PAPER_MAX_ERROR_IMPROVEMENT_PCT,
    PAPER_OSCILLATION_IMPROVEMENT_PCT,
    markdown_table,
    write_json,
)
from .run_cache import RunCache
from .runner import ORIGINAL, Case, RunOutcome, Variant
from .verdict import INACTIVE_SHARE, RATE_WORSE_PCT, VERDICTS, count, verdict
from .warmup import Warmup

GATEWAYS = ("shipped", "calibrated")
# The covering design calibrates (and evaluates the calibrated gateway on) the plants at this delay:
# every car × actuator once (12 calibrations), every paper-like case included. `--full` calibrates
# every car × actuator × delay.
CALIBRATED_DELAY_S = 0.2
FAMILY_SEEDS = protocol.EVALUATION_SEEDS[:1]
# Issue 12 item 3: the paper's case must improve by at least the paper's figures on this many cars.
PAPER_CASE_MIN_VEHICLES = 3


def _plant_of(case: Case) -> design.Plant:
    kind = next(k for k in design.SETTING_KINDS if protocol.family_setting(case.planner, k) == case.planner_setting)
    return design.Plant(case.vehicle, case.actuator, case.planner, kind, case.command_hz, case.delay_s)


def build(design_rows, seeds, gateways, lateral_flags, configs, calibrations, model_path: Path,
          calibrated_delays, warm: Warmup) -> list[Task]:
    """The campaign's tasks: originals (one per case, no lateral error: pass-through does not read it,
    and one on the warm-up road), then per plant, seed, gateway and lateral-error flag one task: one
    warm-up, then every scenario."""
    tasks: list[Task] = []
    for plant, scenarios in design_rows:
        for seed in seeds:
            original = Variant(ORIGINAL, None, config_path=configs[(plant.vehicle, False)])
            for scenario in scenarios:
                tasks.append(Task((design.scenario_case(plant, scenario, seed, False),), original,
                                  str(original.config_path), False))
            # the warm-up road in pass-through: where the planner alone leaves it, if it does
            tasks.append(Task((warm.case_for(design.scenario_case(plant, scenarios[0], seed, False)),), original,
                              str(original.config_path), False))
            for gateway in gateways:
                if gateway == "calibrated" and (plant.delay_s not in calibrated_delays
                                                or calibrations[plant.calibration_key]["failed"]):
                    continue
                for lat in lateral_flags:
                    if gateway == "shipped":
                        variant = Variant("shipped", model_path, config_path=configs[(plant.vehicle, lat)])
                    else:
                        cal = calibrations[plant.calibration_key]
                        variant = Variant("calibrated", Path(cal["model_path"]),
                                          config_path=Path(cal["configs"][str(lat)]))
                    cases = tuple(design.scenario_case(plant, sc, seed, lat) for sc in scenarios)
                    tasks.append(Task(cases, variant, str(variant.config_path), False, warm))
    return tasks


def case_row(out: RunOutcome, original: RunOutcome, original_warmup: RunOutcome | None = None) -> dict:
    """One object of summary.json: the case, the figures, the verdict, and how its warm-up ended."""
    c, m, b = out.case, out.metrics, original.metrics
    plant = _plant_of(c)
    v = verdict(base_max_e_m=b.max_abs_lateral_error_m, base_rate=b.rms_sw_rate_rad_s,
                base_completed=bool(original.result.completed), max_e_m=m.max_abs_lateral_error_m,
                rate=m.rms_sw_rate_rad_s, completed=bool(out.result.completed), applied_share=m.applied_share)
    adaptation = out.adaptation or {}
    warm = out.warmup or {}
    return {
        "vehicle": c.vehicle, "actuator": c.actuator, "planner": c.planner, "setting_kind": plant.setting_kind,
        "setting": c.planner_setting, "rate_hz": c.command_hz, "delay_s": c.delay_s, "scenario": design.scenario_name(c),
        "seed": c.seed, "gateway": out.variant, "lateral_error_published": c.publish_lateral_error,
        "paper_like": design.is_paper_like(plant, design.scenario_name(c)),
        "original": {"max_abs_e_m": b.max_abs_lateral_error_m, "rms_e_m": b.rms_lateral_error_m,
                     "rms_sw_rate_deg_s": math.degrees(b.rms_sw_rate_rad_s),
                     "rms_sw_rate_below_2hz_deg_s": math.degrees(b.rms_sw_rate_lowpass_rad_s),
                     "completed": bool(original.result.completed)},
        "max_abs_e_m": m.max_abs_lateral_error_m, "rms_e_m": m.rms_lateral_error_m,
        "rms_sw_rate_deg_s": math.degrees(m.rms_sw_rate_rad_s),
        "rms_sw_rate_below_2hz_deg_s": math.degrees(m.rms_sw_rate_lowpass_rad_s),
        "u1_applied_share": m.applied_share, "completed": bool(out.result.completed),
        "max_e_improvement_pct": improvement_pct(b.max_abs_lateral_error_m, m.max_abs_lateral_error_m),
        "rms_rate_improvement_pct": improvement_pct(b.rms_sw_rate_rad_s, m.rms_sw_rate_rad_s),
        "g_final": adaptation.get("g"), "g_reason": adaptation.get("reason"),
        "g_after_warmup": warm.get("g_final"), "warmup_s": warm.get("duration_s"),
        **_warmup_fields(warm, original_warmup),
        "verdict": v,
    }


# A warm-up that left the road less than this before the pass-through one did (or where that one
# stayed on) counts as the gateway's (one planner period of slack against the same-time departure).
WARMUP_DEPARTURE_SLACK_S = 0.1


def _warmup_fields(warm: dict, original: RunOutcome | None) -> dict:
    """Whether the warm-up left the road, and whether the gateway did it: it left the road where the
    pass-through warm-up (the same road, plant and noise seed, the planner alone) stayed on it, or
    earlier. Until g first leaves 0 the two drives are the same drive (pass-through is exact)."""
    left = bool(warm.get("left_road", False))
    if original is None:
        return {"warmup_left_road": left, "warmup_g_max": warm.get("g_max"), "original_warmup_left_road": None,
                "original_warmup_s": None, "warmup_off_road_by_gateway": None}
    base_left = bool(original.result.left_road)
    by_gateway = left and (not base_left or float(warm["duration_s"]) < float(original.result.duration_s)
                           - WARMUP_DEPARTURE_SLACK_S)
    return {"warmup_left_road": left, "warmup_g_max": warm.get("g_max"), "original_warmup_left_road": base_left,
            "original_warmup_s": float(original.result.duration_s), "warmup_off_road_by_gateway": by_gateway}


def summarize_family(rows: list[dict]) -> dict:
    """Verdict counts per gateway × lateral error, the paper-like cases, the planners' own best settings."""
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(_group(r), []).append(r)
    counts = {g: count(r["verdict"] for r in rs) for g, rs in sorted(groups.items())}
    best = {}
    for g, rs in sorted(groups.items()):
        mine = [r for r in rs if r["setting_kind"] == "best"]
        if mine:
            best[g] = {**_means(mine), "dlc": _means([r for r in mine if r["scenario"] == "dlc"])}
    paper = [r for r in rows if r["paper_like"]]
    paper_ok: dict[str, dict] = {}
    for g in sorted(groups):
        mine = [r for r in paper if _group(r) == g]
        meets = [r for r in mine if r["max_e_improvement_pct"] >= PAPER_MAX_ERROR_IMPROVEMENT_PCT
                 and r["rms_rate_improvement_pct"] >= PAPER_OSCILLATION_IMPROVEMENT_PCT]
        # a car meets the paper on a seed where one of its paper-like cases does; over several seeds the
        # figure that counts is every seed's (any seed's would reward the lucky draw)
        by_seed = {str(seed): sorted({r["vehicle"] for r in meets if r["seed"] == seed})
                   for seed in sorted({r["seed"] for r in mine})}
        every = sorted(set.intersection(*(set(v) for v in by_seed.values()))) if by_seed else []
        paper_ok[g] = {"vehicles_meeting_paper": sorted({r["vehicle"] for r in meets}), "cases": len(mine),
                       "by_seed": by_seed, "vehicles_meeting_paper_on_every_seed": every}
    lost = [r for r in rows if r["original"]["completed"] and r["original"]["max_abs_e_m"] <= 2.0
            and r["verdict"] == "diverged"]
    warmups: dict[str, dict] = {}
    for g, rs in sorted(groups.items()):
        # one warm-up per plant (rows of one plant share it)
        drives = {(r["vehicle"], r["actuator"], r["planner"], r["setting"], r["rate_hz"], r["delay_s"], r["seed"]): r
                  for r in rs}.values()
        warmups[g] = {"drives": len(drives), "left_road": sum(bool(r.get("warmup_left_road")) for r in drives),
                      "left_road_by_gateway": sum(bool(r.get("warmup_off_road_by_gateway")) for r in drives)}
    return {"counts": counts, "own_best_setting": best, "paper_like": paper_ok,
            "diverged_where_original_completes": len(lost), "warmups_off_road": warmups}


def _means(rows: list[dict]) -> dict:
    """Cases, mean improvements and the share better of some rows (None where there are none)."""
    n = len(rows)
    if not n:
        return {"cases": 0, "mean_max_e_improvement_pct": None, "mean_rms_rate_improvement_pct": None,
                "share_better": None}
    return {"cases": n, "mean_max_e_improvement_pct": float(np.mean([r["max_e_improvement_pct"] for r in rows])),
            "mean_rms_rate_improvement_pct": float(np.mean([r["rms_rate_improvement_pct"] for r in rows])),
            "share_better": sum(r["verdict"] == "better" for r in rows) / n}


def _group(r: dict) -> str:
    return f"{r['gateway']}, lateral error {'published' if r['lateral_error_published'] else 'not published'}"


ROW_COLUMNS = [
    ("vehicle", "car", ""), ("actuator", "actuator", ""), ("planner", "planner", ""),
    ("setting", "setting", "{:g}"), ("rate_hz", "Hz", "{:g}"), ("delay_s", "τ [s]", "{:g}"),
    ("scenario", "scenario", ""), ("seed", "seed", "{}"), ("gateway", "gateway", ""), ("lat", "lat. err.", ""),
    ("base_e", "original max e [m]", "{:.3f}"), ("max_abs_e_m", "max e [m]", "{:.3f}"),
    ("max_e_improvement_pct", "max e [%]", "{:+.1f}"), ("rms_rate_improvement_pct", "RMS sw-rate [%]", "{:+.1f}"),
    ("applied_pct", "u1 applied [%]", "{:.0f}"), ("g_final", "final g", "{:.2f}"), ("g_reason", "why", ""),
    ("verdict", "verdict", ""),
]


def render(data: dict) -> str:
    s = data["summary"]
    p = data["protocol"]
    lines = [
        "# Family evaluation", "",
        f"{p['design']} design: {p['cases']} compensated runs on {p['plants']} plants "
        f"({len(p['vehicles'])} cars {p['vehicles']} × actuators {p['actuators']} × planners {p['planners']} "
        f"at settings {p['settings']}; rates {p['rates_hz']} Hz; delays {p['delays_s']} s; scenarios "
        f"{p['scenarios']}), evaluation seeds {p['seeds']}; gateways {p['gateways']}, each with the planner's "
        f"lateral error published {p['lateral_error']}. Before every compensated run: a warm-up drive "
        f"(road {p['warmup']['road_seed']}, at most {p['warmup']['max_s']:g} s) in the same gateway. "
        f"Runtime {p['runtime_s'] / 60:.1f} min with {p['jobs']} workers{_resumed(p)}.", "",
        f"Verdicts: diverged = left the road (max e > 2 m: every run, warm-ups too, ends there, as a safety "
        f"driver would take over; its figures are those of the stretch before) or did not complete; worse = max e more than "
        f"{protocol.MATERIALLY_WORSE_PCT:g} % or raw RMS steering-wheel rate more than {RATE_WORSE_PCT:g} % above "
        f"the original; inactive = u1 applied in under {INACTIVE_SHARE:.0%} of the cycles (counted apart); "
        f"better = max e more than {protocol.MATERIALLY_WORSE_PCT:g} % below; else same.", "",
        "## Verdicts per gateway", "",
        "| gateway | " + " | ".join(VERDICTS) + " |", "| --- | " + " | ".join("---" for _ in VERDICTS) + " |",
        *[f"| {g} | " + " | ".join(str(c[v]) for v in VERDICTS) + " |" for g, c in s["counts"].items()], "",
        f"Runs that left the road where the original completed: {s['diverged_where_original_completes']}.", "",
        "Warm-up drives that left the road (the drive ends there): "
        + "; ".join(f"{g}: {w['left_road']} of {w['drives']}, {w['left_road_by_gateway']} of them where the "
                    f"planner alone stayed on the road or left it later"
                    for g, w in s.get("warmups_off_road", {}).items()) + ".", "",
        "## At each planner's own best setting (chosen on tuning seeds)", "",
        "| gateway | scenarios | cases | mean max e [%] | mean RMS sw-rate [%] | share better |",
        "| --- | --- | --- | --- | --- | --- |",
        *[f"| {g} | {what} | {b['cases']} | {b['mean_max_e_improvement_pct']:+.2f} | "
          f"{b['mean_rms_rate_improvement_pct']:+.2f} | {b['share_better']:.0%} |"
          for g, best in s["own_best_setting"].items()
          for what, b in (("all", best), ("DLC only", best.get("dlc"))) if b and b["cases"]], "",
        f"## Paper-like DLC cases (rule's setting, 30 km/h, τ 0.2 s, 20 Hz); paper: +{PAPER_MAX_ERROR_IMPROVEMENT_PCT} % "
        f"max e, +{PAPER_OSCILLATION_IMPROVEMENT_PCT} % RMS rate", "",
        *[_paper_line(g, v) for g, v in s["paper_like"].items()], "",
        markdown_table([_table_row(r) for r in data["cases"] if r["paper_like"]], ROW_COLUMNS), "",
        "![family](family.png)", "",
        "## Every case", "", markdown_table([_table_row(r) for r in data["cases"]], ROW_COLUMNS), "",
    ]
    if p.get("notes"):
        lines[2:2] = ["Notes: " + " ".join(p["notes"]), ""]
    return "\n".join(lines)


def _paper_line(group: str, v: dict) -> str:
    by_seed = v.get("by_seed", {})
    if len(by_seed) <= 1:
        return f"- {group}: cars meeting both paper figures: {v['vehicles_meeting_paper'] or 'none'} (of {v['cases']} cases)"
    seeds = "; ".join(f"seed {seed}: {cars or 'none'}" for seed, cars in by_seed.items())
    return (f"- {group}: cars meeting both paper figures on every seed: "
            f"{v['vehicles_meeting_paper_on_every_seed'] or 'none'} (of {v['cases']} cases; {seeds})")


def _table_row(r: dict) -> dict:
    return {**r, "lat": "yes" if r["lateral_error_published"] else "no", "base_e": r["original"]["max_abs_e_m"],
            "applied_pct": 100.0 * r["u1_applied_share"]}


def plot(data: dict, path: Path) -> Path:
    """Left: verdict counts per gateway; right: max-error vs RMS-rate improvement per case."""
    from .report import _plt, _save

    plt = _plt()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 4.8))
    counts = data["summary"]["counts"]
    names = list(counts)
    colours = {"better": "tab:green", "same": "0.7", "worse": "tab:red", "inactive": "tab:blue",
               "diverged": "black"}
    left = np.zeros(len(names))
    for v in VERDICTS:
        widths = np.array([counts[n][v] for n in names], dtype=float)
        ax1.barh(names, widths, left=left, color=colours[v], label=v)
        left += widths
    ax1.set_xlabel("cases")
    ax1.set_title("Verdicts")
    ax1.legend(fontsize=8, loc="lower right")
    ax1.tick_params(axis="y", labelsize=8)
    markers = {"better": "o", "same": "o", "worse": "x", "inactive": ".", "diverged": "s"}
    for v in VERDICTS:
        rs = [r for r in data["cases"] if r["verdict"] == v]
        if rs:
            ax2.scatter([max(-100.0, r["rms_rate_improvement_pct"]) for r in rs],
                        [max(-100.0, r["max_e_improvement_pct"]) for r in rs], s=12, marker=markers[v],
                        color=colours[v], label=f"{v} ({len(rs)})")
    ax2.axhline(-protocol.MATERIALLY_WORSE_PCT, color="tab:red", lw=0.8, ls=":")
    ax2.axvline(-RATE_WORSE_PCT, color="tab:red", lw=0.8, ls=":")
    ax2.set_xlabel("RMS steering-wheel rate improvement [%] (clipped at -100)")
    ax2.set_ylabel("max-error improvement [%] (clipped at -100)")
    ax2.set_title("Every compensated case vs its original")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=8)
    return _save(fig, path)


def run_family(*, config_path: Path, base: GatewayConfig, out_dir: Path, jobs: int | None, progress: bool,
               full: bool = False, seeds=None, gateways=None, lateral=None, cluster: str | None = None,
               work_dir: Path | None = None, limit: int | None = None, quiet: bool = False,
               vehicles=None, actuators=None, planners=None, scenarios=None, warmup: Warmup | None = None,
               rates=None, delays=None, setting_kinds=None, tuning: bool = False, fresh: bool = False) -> dict:
    """Drive the family's design and write its report to `out_dir`.

    The work folder keeps the per-car configs, the calibrations and every finished task (run_cache):
    a campaign that stops resumes where it stopped; `fresh` runs every task again.
    """
    started = time.perf_counter()
    if base.model is None:
        raise UserError(f"{config_path}: model: the config names no model to evaluate")
    seeds = tuple(seeds or (protocol.TUNING_SEEDS[:1] if tuning else FAMILY_SEEDS))
    notes = []
    if tuning:   # diagnosing a case on seeds the acceptance never sees; evaluation seeds stay apart
        bad = set(seeds) - set(protocol.TUNING_SEEDS)
        if bad:
            raise UserError(f"--tuning: {sorted(bad)} are not tuning seeds {list(protocol.TUNING_SEEDS)}")
        notes.append(f"TUNING seeds {list(seeds)} (--tuning): a diagnosis, not the acceptance.")
    else:
        bad = set(seeds) & set(protocol.TUNING_SEEDS)
        if bad:
            raise UserError(f"--seeds: {sorted(bad)} are tuning seeds; the family evaluates on evaluation seeds "
                            f"only (--tuning to diagnose on them)")
    ax = design.axes()
    if not ax["world"]:
        notes.append("gateway/sim/world.py is missing: only today's car, ECU and planner.")
    for key, chosen in (("vehicles", vehicles), ("actuators", actuators), ("planners", planners)):
        if chosen:
            unknown = set(chosen) - set(ax[key])
            if unknown:
                raise UserError(f"--{key}: {sorted(unknown)} unknown (known: {', '.join(ax[key])})")
            ax[key] = tuple(chosen)
    for planner in ax["planners"]:          # fail before the campaign, not after it
        for kind in design.SETTING_KINDS:
            protocol.family_setting(planner, kind)
    rows_design = design.full_design(ax) if full else design.covering_design(ax)
    missing = design.check_coverage(rows_design, ax)
    if missing:
        raise RuntimeError(f"covering design misses {missing}")
    if scenarios:
        unknown = set(scenarios) - set(design.SCENARIOS)
        if unknown:
            raise UserError(f"--scenarios: {sorted(unknown)} unknown (family: {', '.join(design.SCENARIOS)})")
        rows_design = [(p, tuple(s for s in sc if s in scenarios)) for p, sc in rows_design]
        rows_design = [(p, sc) for p, sc in rows_design if sc]
        notes.append(f"only the scenarios {list(scenarios)} (--scenarios).")
    rows_design = design.select(rows_design, rates=rates, delays=delays, setting_kinds=setting_kinds)
    if rates or delays or setting_kinds:
        if not rows_design:
            raise UserError("--rates / --delays / --settings: no plant of the design has them"
                            + ("" if full else " (--full for every rate × delay × setting)"))
        notes.append(f"only the plants at rates {list(rates or ax['rates'])} Hz, delays "
                     f"{list(delays or design.DELAYS_S)} s, settings {list(setting_kinds or design.SETTING_KINDS)}.")
    if limit:
        rows_design = rows_design[:limit]
        notes.append(f"only the first {limit} plants of the design (--limit).")
    gateways = tuple(gateways or GATEWAYS)
    calibrated_delays = design.DELAYS_S if full else (CALIBRATED_DELAY_S,)
    if "calibrated" in gateways and not full:
        notes.append(f"the calibrated gateway on the plants at tau = {CALIBRATED_DELAY_S:g} s only (every car × "
                     f"actuator, every paper-like case; --full calibrates every delay).")
    if lateral is None:
        lateral = (False, True) if lateral_error_supported() else (False,)
        if not lateral_error_supported():
            notes.append("this checkout's config has no planner_lateral_error role: lateral error not published.")
    work = work_dir or Path("out") / "family-work"
    configs = {}
    for vehicle in sorted({p.vehicle for p, _ in rows_design}):
        for lat in (False, True):
            if lat and lat not in lateral:
                continue
            name = f"{vehicle}{'-laterr' if lat else ''}.yaml"
            configs[(vehicle, lat)] = write_vehicle_config(config_path, work / "configs" / name, vehicle,
                                                           lateral_error=lat)
    calibrations: dict = {}
    calib_s = 0.0
    if "calibrated" in gateways:
        t0 = time.perf_counter()
        keys = sorted({p.calibration_key for p, _ in rows_design if p.delay_s in calibrated_delays})
        cal_tasks = [CalibrationTask(key, str(work), str(configs[(key[0], False)]), str(base.model.path))
                     for key in keys]
        for cal in map_calls(calibrate_plant, cal_tasks, jobs=jobs, cluster=cluster):
            entry = dict(cal.__dict__)
            if cal.failed:
                calibrations[tuple(cal.key)] = entry
                continue
            entry["configs"] = {}
            for lat in lateral:
                target = Path(cal.config_path).with_name(f"gateway{'-laterr' if lat else ''}-eval.yaml")
                entry["configs"][str(lat)] = str(_vehicle_calibrated(Path(cal.config_path), target, key_vehicle(cal),
                                                                     lat))
            calibrations[tuple(cal.key)] = entry
        calib_s = time.perf_counter() - t0
    failed = {k: v["failed"] for k, v in calibrations.items() if v["failed"]}
    if failed:
        notes.append(f"calibrate refused the logs of {len(failed)} of {len(calibrations)} plants (no calibrated "
                     f"gateway there): " + "; ".join(f"{k[0]}/{k[1]}/tau {k[2]:g}: {why}" for k, why in failed.items()))
    tasks = build(rows_design, seeds, gateways, lateral, configs, calibrations, base.model.path, calibrated_delays,
                  warmup or Warmup())
    cache = None if fresh else RunCache(work / "runs")
    outcomes = run_tasks(tasks, config_path, jobs=jobs, progress=progress, desc="family", cluster=cluster,
                         cache=cache)
    originals = {o.case: o for o in outcomes if o.variant == ORIGINAL}
    from dataclasses import replace

    warm = warmup or Warmup()
    cases = []
    for o in outcomes:
        if o.variant == ORIGINAL:
            continue
        base_case = replace(o.case, publish_lateral_error=False)
        cases.append(case_row(o, originals[base_case], originals.get(warm.case_for(base_case))))
    runtime = time.perf_counter() - started
    data = {
        "protocol": {"design": "full" if full else "covering", "plants": len(rows_design), "cases": len(cases),
                     "vehicles": list(ax["vehicles"]), "actuators": list(ax["actuators"]),
                     "planners": list(ax["planners"]),
                     "settings": {p: {k: protocol.family_setting(p, k) for k in design.SETTING_KINDS}
                                  for p in ax["planners"]},
                     "rates_hz": list(ax["rates"]), "delays_s": list(design.DELAYS_S),
                     "scenarios": list(design.SCENARIOS), "seeds": list(seeds), "gateways": list(gateways),
                     "calibrated_delays_s": list(calibrated_delays),
                     "lateral_error": [bool(x) for x in lateral],
                     "warmup": {"road_seed": (warmup or Warmup()).road_seed,
                                "duration_s": (warmup or Warmup()).duration_s, "max_s": 300.0},
                     "jobs": jobs, "cluster": cluster, "runtime_s": runtime, "calibration_s": calib_s,
                     "tasks": len(tasks), "tasks_from_cache": cache.hits if cache else 0,
                     "calibrations": {f"{k[0]}/{k[1]}/{k[2]:g}": {"tau_s": v["tau_s"], "chosen": v["chosen"],
                                                                 "failed": v["failed"]}
                                      for k, v in calibrations.items()},
                     "notes": notes},
        "summary": summarize_family(cases),
        "cases": cases,
    }
    return _write_report(data, out_dir, quiet)


def _write_report(data: dict, out_dir: Path, quiet: bool) -> dict:
    """summary.json, the figure and summary.md (and the summary's head on stdout)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json(out_dir / "summary.json", data)
    plot(data, out_dir / "family.png")
    text = render(data)
    (out_dir / "summary.md").write_text(text)
    if not quiet:
        print(text[: text.find("## Every case")])
    return data


RESUMMARIZED_NOTE = ("summary, figure and this page recomputed from the cases below by `evaluate family "
                     "--summarize-only` (the runs are those of the campaign described here).")


def resummarize(out_dir: Path, quiet: bool = False) -> dict:
    """Recompute a report's summary, figure and summary.md from its summary.json's cases, with this
    code's summary rules: no run is driven again (a campaign of hours need not be re-run when only the
    way it is summed up changes)."""
    import json

    path = out_dir / "summary.json"
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise UserError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise UserError(f"{path}: not JSON ({exc})") from None
    if not isinstance(data, dict) or not isinstance(data.get("cases"), list) or "protocol" not in data:
        raise UserError(f"{path}: not a family report (it needs 'protocol' and 'cases')")
    data["summary"] = summarize_family(data["cases"])
    notes = data["protocol"].setdefault("notes", [])
    if RESUMMARIZED_NOTE not in notes:
        notes.append(RESUMMARIZED_NOTE)
    return _write_report(data, out_dir, quiet)


def _resumed(p: dict) -> str:
    """How much of the campaign an earlier, stopped run of it did (taken from the work folder)."""
    hits = p.get("tasks_from_cache", 0)
    if not hits:
        return ""
    return (f"; {hits} of {p['tasks']} tasks were finished by an earlier run of this campaign (the work "
            f"folder's run cache: same code, libraries, configs and models), so this runtime is the rest's")


def key_vehicle(cal) -> str:
    return str(cal.key[0])


def _vehicle_calibrated(source: Path, target: Path, vehicle: str, lat: bool) -> Path:
    """The calibrated config with (or without) the lateral-error role; its own settings otherwise kept."""
    return write_vehicle_config(source, target, vehicle, lateral_error=lat)
