"""Family evaluation (issue 10 items 4-5), the warm-up harness (issue 12 item 3), campaigns on Dask (issue 13).

Every closed-loop run here uses evaluation seed 7 (chosen before it was run, as in test_evaluate.py).
"""

from __future__ import annotations

import json
import logging
import math
import subprocess
import sys

import pytest

from dbw_gateway.evaluate import family_design as design
from dbw_gateway.evaluate.campaign import run_campaign
from dbw_gateway.evaluate.runner import Case, Variant
from dbw_gateway.evaluate.verdict import VERDICTS, count, verdict
from tests.conftest import DEFAULT_CONFIG, REPO

MODEL = REPO / "models" / "tdnn_default.onnx"
SEED = 7


def _v(**kw) -> str:
    args = dict(base_max_e_m=0.20, base_rate=1.0, base_completed=True, max_e_m=0.20, rate=1.0, completed=True,
                applied_share=0.5)
    args.update(kw)
    return verdict(**args)


def test_verdicts_follow_the_written_rule():
    assert _v() == "same"
    assert _v(max_e_m=0.189) == "better"            # 5.5 % below
    assert _v(max_e_m=0.191) == "same"              # 4.5 % below
    assert _v(max_e_m=0.211) == "worse"             # 5.5 % above
    assert _v(max_e_m=0.209) == "same"
    assert _v(rate=1.11) == "worse"                 # raw RMS rate 11 % above, max e unchanged
    assert _v(max_e_m=0.10, rate=1.11) == "worse"   # a better max error does not buy a rougher wheel
    assert _v(rate=1.09, max_e_m=0.10) == "better"
    assert _v(applied_share=0.09, max_e_m=0.10) == "inactive"   # stayed out: never "better"
    assert _v(applied_share=0.09) == "inactive"                 # ... nor "same"
    assert _v(applied_share=0.09, max_e_m=0.30) == "worse"      # harm is never hidden under inactive
    assert _v(completed=False) == "diverged"
    assert _v(max_e_m=2.5) == "diverged"
    assert _v(base_max_e_m=2.5, max_e_m=0.3) == "better"        # the original left the road, it did not
    assert count(["better", "worse", "worse"]) == {"better": 1, "same": 0, "worse": 2, "inactive": 0,
                                                   "diverged": 0}
    assert set(VERDICTS) == {"better", "same", "worse", "inactive", "diverged"}


def test_covering_design_covers_every_combination_at_each_rate_and_delay():
    ax = design.axes()
    rows = design.covering_design(ax)
    assert design.check_coverage(rows, ax) == []
    combos = design.combinations(ax)
    full = design.full_design(ax)
    assert len(full) == len(combos) * 2 * len(ax["rates"]) * len(design.DELAYS_S)
    # three plants per combination (the DLC and one or two more), plus the paper-like DLC where the square missed it
    assert sum(len(sc) > 1 for _, sc in rows) == 3 * len(combos)
    assert all(len(sc) in (1, 2, 3) and sc[0] == "dlc" for _, sc in rows)
    # the DLC at both settings of every combination (the own-best setting's figure includes the paper's manoeuvre)
    assert {(p.vehicle, p.actuator, p.planner, p.setting_kind) for p, _ in rows} == \
        {(*c, kind) for c in combos for kind in design.SETTING_KINDS}
    assert len(rows) <= 4 * len(combos)
    # all nine rate × delay pairs occur once there are at least three combinations
    if len(combos) >= 3:
        assert {(p.command_hz, p.delay_s) for p, _ in rows} == {(r, d) for r in ax["rates"] for d in design.DELAYS_S}
    # a design without the DLC at the paper's point is refused
    broken = [(p, sc) for p, sc in rows if not any(design.is_paper_like(p, s) for s in sc)]
    assert design.check_coverage(broken, ax)
    # ... and so is one whose own-best plants skip the DLC
    no_best_dlc = [(p, sc if p.setting_kind == "rule" else tuple(s for s in sc if s != "dlc")) for p, sc in rows]
    assert any("DLC at the best setting" in m for m in design.check_coverage(no_best_dlc, ax))


def _full_gain_config():
    """The shipped config with g = 1 from the first cycle (no gain adaptation, where the checkout has it)."""
    from dataclasses import fields, replace

    from dbw_gateway.config import load_config

    base = load_config(DEFAULT_CONFIG)
    if "adaptation" in {f.name for f in fields(base)}:
        from dbw_gateway.adaptation import AdaptationSettings

        base = replace(base, adaptation=AdaptationSettings(enabled=False))
    return base


def test_warmup_runs_in_the_same_core_with_time_going_forward():
    from dbw_gateway.evaluate import warmup

    base = _full_gain_config()
    case = Case(scenario="dlc", speed_kmh=30.0, seed=SEED, lookahead_gain_s=0.3)
    variant = Variant("tdnn", MODEL)
    short = warmup.Warmup(duration_s=20.0)
    config = warmup.config_for(variant, DEFAULT_CONFIG, base)
    wiring = warmup._build_wiring(config)
    w_result, w_records = warmup._drive(short.case_for(case), config, DEFAULT_CONFIG, wiring, 0.0)
    cycles_after_warmup = wiring.core.counters["cycles"]
    offset = float(w_result.t[-1]) + warmup.DRIVE_GAP_S
    result, records = warmup._drive(case, config, DEFAULT_CONFIG, wiring, offset)
    assert cycles_after_warmup == len(w_records) > 0
    assert wiring.core.counters["cycles"] == len(w_records) + len(records)   # one core counted both drives
    assert records[0]["t"] > w_records[-1]["t"] + warmup.DRIVE_GAP_S - 0.1   # the clock never went back
    assert all(b["t"] > a["t"] for a, b in zip(records, records[1:], strict=False))
    # the warm-up is on another road, with another noise seed, same plant
    assert short.case_for(case).scenario == "rich" and short.case_for(case).seed != case.seed
    out = warmup.run_with_warmup(case, variant, DEFAULT_CONFIG, base=base, warmup=short)
    assert out.warmup["duration_s"] <= warmup.MAX_WARMUP_S
    assert 0.0 <= out.warmup["g_final"] <= 1.0 and out.adaptation is not None
    assert out.records[0]["t"] > out.warmup["t"][-1]
    assert out.metrics.applied_share > 0.5 and out.result.completed


def test_one_warmup_then_forked_runs_equal_a_warmup_before_each_run():
    """The shared warm-up (forked copies of the warmed-up gateway) is exact: same as driving it again."""
    from dbw_gateway.config import load_config
    from dbw_gateway.evaluate import warmup

    base = load_config(DEFAULT_CONFIG)   # with the gain adaptation where the checkout has it
    variant = Variant("tdnn", MODEL)
    short = warmup.Warmup(duration_s=20.0)
    cases = [Case(scenario="dlc", speed_kmh=30.0, seed=SEED, lookahead_gain_s=0.3),
             Case(scenario="uturn", seed=SEED, lookahead_gain_s=0.3)]
    shared = warmup.run_after_warmup(cases, variant, DEFAULT_CONFIG, base=base, warmup=short)
    again = [warmup.run_with_warmup(c, variant, DEFAULT_CONFIG, base=base, warmup=short) for c in cases]
    assert [o.case for o in shared] == cases
    for a, b in zip(shared, again, strict=True):
        assert a.metrics.as_dict() == b.metrics.as_dict()
        assert (a.result.x == b.result.x).all() and a.warmup == b.warmup
    with pytest.raises(ValueError, match="do not share one warm-up"):
        warmup.run_after_warmup([cases[0], Case(scenario="dlc", seed=SEED + 1)], variant, DEFAULT_CONFIG,
                                base=base, warmup=short)


def _one_family_case(tmp_path, out, *extra):
    return subprocess.run(
        [sys.executable, "-m", "dbw_gateway.cli", "evaluate", "family", "--gateways", "shipped", "--limit", "1",
         "--scenarios", "dlc", "--lateral-error", "not-published", "--seeds", str(SEED), "--warmup-s", "20", "--work",
         str(tmp_path / "work"), "-o", str(out), "--no-progress", "-j", "1", *extra],
        cwd=tmp_path, capture_output=True, text=True, timeout=300)


def test_one_family_case_end_to_end(tmp_path):
    out = tmp_path / "family"
    proc = _one_family_case(tmp_path, out)
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "summary.json").read_text())
    assert data["protocol"]["tasks_from_cache"] == 0 and data["protocol"]["tasks"] == 3   # original, its warm-up, shipped
    (row,) = data["cases"]
    for key in ("vehicle", "actuator", "planner", "setting", "rate_hz", "delay_s", "scenario", "seed", "gateway",
                "lateral_error_published", "max_abs_e_m", "rms_e_m", "rms_sw_rate_deg_s",
                "rms_sw_rate_below_2hz_deg_s", "u1_applied_share", "g_final", "g_reason", "verdict"):
        assert key in row, key
    assert row["scenario"] == "dlc" and row["seed"] == SEED and row["gateway"] == "shipped"
    assert row["verdict"] in VERDICTS and row["completed"]
    assert row["warmup_s"] is not None and 0 < row["warmup_s"] <= 40
    assert math.isfinite(row["original"]["max_abs_e_m"]) and 0.0 <= row["u1_applied_share"] <= 1.0
    assert (row["verdict"] == "inactive") == (row["u1_applied_share"] < 0.1 and row["verdict"] not in
                                               ("worse", "diverged"))
    assert sum(data["summary"]["counts"]["shipped, lateral error not published"].values()) == 1
    assert (out / "family.png").stat().st_size > 0
    assert "Verdicts per gateway" in (out / "summary.md").read_text()

    # run again on the same work folder: every task comes from its run cache, the report is the same
    proc = _one_family_case(tmp_path, tmp_path / "again")
    assert proc.returncode == 0, proc.stderr
    again = json.loads((tmp_path / "again" / "summary.json").read_text())
    assert again["protocol"]["tasks_from_cache"] == 3
    assert again["cases"] == data["cases"] and again["summary"] == data["summary"]
    assert "3 of 3 tasks were finished by an earlier run" in (tmp_path / "again" / "summary.md").read_text()
    # the summary recomputed from the report's own cases: the same summary, nothing driven
    proc = subprocess.run([sys.executable, "-m", "dbw_gateway.cli", "evaluate", "family", "--summarize-only", "-o",
                           str(out)], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    redone = json.loads((out / "summary.json").read_text())
    assert redone["summary"] == data["summary"] and redone["cases"] == data["cases"]
    assert "--summarize-only" in " ".join(redone["protocol"]["notes"])
    assert not (out / "runs").exists() and "Verdicts per gateway" in (out / "summary.md").read_text()
    proc = subprocess.run([sys.executable, "-m", "dbw_gateway.cli", "evaluate", "family", "--summarize-only", "-o",
                           str(tmp_path / "nothing")], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "summary.json: cannot read it" in proc.stderr and "Traceback" not in proc.stderr
    proc = _one_family_case(tmp_path, tmp_path / "fresh", "--fresh")
    assert proc.returncode == 0, proc.stderr
    fresh = json.loads((tmp_path / "fresh" / "summary.json").read_text())
    assert fresh["protocol"]["tasks_from_cache"] == 0 and fresh["cases"] == data["cases"]


def test_family_refuses_tuning_seeds(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "dbw_gateway.cli", "evaluate", "family", "--seeds", "101", "-o",
                           str(tmp_path / "f")], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "tuning seeds" in proc.stderr and "Traceback" not in proc.stderr


def test_family_tuning_flag_takes_only_tuning_seeds(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "dbw_gateway.cli", "evaluate", "family", "--tuning", "--seeds", "1",
                           "-o", str(tmp_path / "f")], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "not tuning seeds" in proc.stderr and "Traceback" not in proc.stderr


def test_select_picks_plants_out_of_the_design_without_rotating_it():
    ax = {"vehicles": ("mkz", "escort"), "actuators": ("delay", "hydraulic"), "planners": ("pure_pursuit",),
          "rates": design.COMMAND_RATES_HZ}
    full = design.full_design(ax)
    picked = design.select(full, rates=(100.0,), delays=(0.1,), setting_kinds=("rule",))
    assert len(picked) == 4                          # one plant per car × actuator
    (one,) = [r for r in picked if r[0].vehicle == "mkz" and r[0].actuator == "hydraulic"]
    assert one[0] == design.Plant("mkz", "hydraulic", "pure_pursuit", "rule", 100.0, 0.1)
    covering = design.covering_design(ax)
    picked = design.select(covering, rates=(20.0,))
    assert picked and all(p.command_hz == 20.0 for p, _ in picked)
    assert picked == [r for r in covering if r[0].command_hz == 20.0]    # the same plants, in order
    assert design.select(covering) == covering


def test_campaign_on_a_dask_local_cluster_gives_the_pool_results():
    distributed = pytest.importorskip("dask.distributed")
    cases = [Case(scenario="dlc", speed_kmh=30.0, seed=SEED, lookahead_gain_s=k) for k in (0.3, 0.45)]
    variants = [Variant("tdnn", MODEL)]
    pool = run_campaign(cases, variants, DEFAULT_CONFIG, jobs=2, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, silence_logs=logging.ERROR) as cluster:
        dask = run_campaign(cases, variants, DEFAULT_CONFIG, progress=False, cluster=cluster.scheduler_address)
    assert [o.case for o in dask] == [o.case for o in pool] == cases
    assert [o.metrics.as_dict() for o in dask] == [o.metrics.as_dict() for o in pool]
    assert pool[0].metrics.max_abs_lateral_error_m != pool[1].metrics.max_abs_lateral_error_m


def test_unreachable_cluster_is_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "dbw_gateway.cli", "evaluate", "headline", "--variants", "original",
                           "--seeds", str(SEED), "--lookahead", "0.3", "--cluster", "tcp://127.0.0.1:9",
                           "-o", str(tmp_path / "h")], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "--cluster" in proc.stderr and "Traceback" not in proc.stderr


def test_settings_rule_and_own_best_follow_the_protocol():
    from dbw_gateway.evaluate.settings import choose

    rows = [{"setting": 0.2, "cones": 1.8, "max_e": 7.3, "compensated_max_e": 0.10},
            {"setting": 0.3, "cones": 0.0, "max_e": 0.32, "compensated_max_e": 0.11},
            {"setting": 0.5, "cones": 0.0, "max_e": 0.21, "compensated_max_e": 0.23},
            {"setting": 0.9, "cones": 0.0, "max_e": 0.41, "compensated_max_e": 0.48}]
    # rule: the first (most lightly damped) setting with the fewest cones; best: smallest max error each side
    assert choose(rows) == {"rule": 0.3, "best": 0.5, "compensated": 0.2}
    rows[1]["cones"] = 0.4
    assert choose(rows)["rule"] == 0.5


def test_settings_refuse_evaluation_seeds(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "dbw_gateway.cli", "evaluate", "settings", "--seeds", "1,101", "-o",
                           str(tmp_path / "s")], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "evaluation seeds" in proc.stderr and "Traceback" not in proc.stderr


def test_calibration_drives_are_reused_only_while_their_inputs_match(tmp_path):
    """A calibration with other settings (starts, sim check) re-uses the plant's shadow-mode drives; drives
    recorded for another source config are recorded again."""
    from dbw_gateway.evaluate import family_gateways as fg

    source = tmp_path / "car.yaml"
    source.write_text(DEFAULT_CONFIG.read_text())
    task = fg.CalibrationTask(("mkz", "delay", 0.2), str(tmp_path), str(source), "model.onnx")
    folder = fg.calibration_dir(tmp_path, task.key)
    folder.mkdir(parents=True)
    logs = [folder / f"shadow-road{road}.blf" for road in fg.CALIBRATION_ROAD_SEEDS]
    for log in logs:
        log.write_bytes(b"drive")
    (folder / "recording.json").write_text(json.dumps(fg._recording_inputs(task)))
    assert fg.drives_recorded(task, folder)
    assert fg._record(task, folder, None, source) == logs        # nothing driven: config None is never used
    assert fg._inputs(task)["sim_check"] is fg.CALIBRATION_SIM_CHECK is True
    logs[-1].unlink()
    assert not fg.drives_recorded(task, folder)
    logs[-1].write_bytes(b"drive")
    source.write_text(DEFAULT_CONFIG.read_text() + "\n# another car\n")
    assert not fg.drives_recorded(task, folder)


def _row(scenario: str, kind: str, max_e_pct: float, rate_pct: float, verdict_: str, **warm) -> dict:
    return {"gateway": "shipped", "lateral_error_published": False, "setting_kind": kind, "scenario": scenario,
            "vehicle": "mkz", "actuator": "delay", "planner": "pure_pursuit", "setting": 0.5 if kind == "best" else 0.35,
            "rate_hz": 20.0, "delay_s": 0.2, "seed": 1, "paper_like": False, "max_e_improvement_pct": max_e_pct,
            "rms_rate_improvement_pct": rate_pct, "verdict": verdict_,
            "original": {"completed": True, "max_abs_e_m": 0.3}, **warm}


def test_own_best_figures_are_given_over_all_cases_and_over_the_dlc_alone():
    from dbw_gateway.evaluate.family import render, summarize_family

    rows = [_row("dlc", "best", 10.0, 4.0, "better"), _row("uturn", "best", -0.4, 0.2, "same"),
            _row("road22", "best", 0.0, 0.0, "inactive"),
            _row("dlc", "rule", 50.0, 20.0, "better", warmup_left_road=True, warmup_off_road_by_gateway=True)]
    warmups = summarize_family(rows)["warmups_off_road"]["shipped, lateral error not published"]
    assert warmups == {"drives": 2, "left_road": 1, "left_road_by_gateway": 1}     # one warm-up per plant
    best = summarize_family(rows)["own_best_setting"]["shipped, lateral error not published"]
    assert best["cases"] == 3 and best["mean_max_e_improvement_pct"] == pytest.approx(3.2)
    assert best["share_better"] == pytest.approx(1 / 3)
    assert best["dlc"] == {"cases": 1, "mean_max_e_improvement_pct": 10.0, "mean_rms_rate_improvement_pct": 4.0,
                           "share_better": 1.0}
    no_dlc = summarize_family(rows[1:3])["own_best_setting"]["shipped, lateral error not published"]
    assert no_dlc["dlc"]["cases"] == 0 and no_dlc["dlc"]["mean_max_e_improvement_pct"] is None
    protocol_ = {"design": "covering", "cases": 3, "plants": 1, "vehicles": ["mkz"], "actuators": ["delay"],
                 "planners": ["pure_pursuit"], "settings": {}, "rates_hz": [20.0], "delays_s": [0.2],
                 "scenarios": ["dlc"], "seeds": [1], "gateways": ["shipped"], "lateral_error": [False],
                 "warmup": {"road_seed": 41, "max_s": 300.0}, "runtime_s": 1.0, "jobs": 1}
    text = render({"summary": summarize_family(rows[1:3]), "protocol": protocol_, "cases": []})
    assert "| all | 2 | -0.20 | +0.10 | 0% |" in text and "DLC only" not in text
    assert "0 of 1, 0 of them where the planner alone" in text


def test_a_warm_up_off_the_road_is_the_gateways_only_where_the_planner_alone_stayed_on_or_left_later():
    from types import SimpleNamespace

    from dbw_gateway.evaluate.family import _warmup_fields

    def original(left: bool, duration: float):
        return SimpleNamespace(result=SimpleNamespace(left_road=left, duration_s=duration))

    left = {"left_road": True, "duration_s": 120.0, "g_max": 1.0}
    assert _warmup_fields(left, original(False, 300.0))["warmup_off_road_by_gateway"] is True
    assert _warmup_fields(left, original(True, 150.0))["warmup_off_road_by_gateway"] is True     # earlier
    assert _warmup_fields(left, original(True, 120.0))["warmup_off_road_by_gateway"] is False    # the same drive
    assert _warmup_fields(left, original(True, 90.0))["warmup_off_road_by_gateway"] is False     # kept on longer
    on = {"left_road": False, "duration_s": 300.0, "g_max": 1.0}
    assert _warmup_fields(on, original(True, 90.0))["warmup_off_road_by_gateway"] is False
    assert _warmup_fields(left, None)["warmup_off_road_by_gateway"] is None
    assert _warmup_fields(left, None).keys() == _warmup_fields(left, original(True, 90.0)).keys()   # same columns


def test_every_family_run_stops_where_the_car_leaves_the_road():
    from dbw_gateway.evaluate.runner import sim_inputs
    from dbw_gateway.evaluate.verdict import DIVERGED_MAX_ERROR_M
    from dbw_gateway.evaluate.warmup import Warmup

    ax = design.axes()
    plant = design.covering_design(ax)[0][0]
    for scenario in design.SCENARIOS:
        case = design.scenario_case(plant, scenario, 1, False)
        for c in (case, Warmup().case_for(case)):          # the warm-up drive too
            assert sim_inputs(c, DEFAULT_CONFIG)[1].stop_off_road_m == DIVERGED_MAX_ERROR_M
    assert sim_inputs(Case(), DEFAULT_CONFIG)[1].stop_off_road_m is None    # other campaigns drive on


def test_paper_figures_over_several_seeds_count_the_cars_that_meet_them_on_every_seed():
    from dbw_gateway.evaluate.family import _paper_line, summarize_family

    def paper(vehicle, seed, max_e_pct, rate_pct):
        return {**_row("dlc", "rule", max_e_pct, rate_pct, "better"), "vehicle": vehicle, "seed": seed,
                "paper_like": True}

    rows = [paper("mkz", 202, 60.0, 30.0), paper("mkz", 203, 58.0, 28.0),
            paper("escort", 202, 61.0, 27.0), paper("escort", 203, 60.0, 25.0),     # rate missed on 203
            paper("bmw320i", 202, 40.0, 30.0), paper("bmw320i", 203, 50.0, 30.0)]  # max e missed on 202
    (v,) = summarize_family(rows)["paper_like"].values()
    assert v["by_seed"] == {"202": ["escort", "mkz"], "203": ["bmw320i", "mkz"]}
    assert v["vehicles_meeting_paper_on_every_seed"] == ["mkz"]
    assert v["vehicles_meeting_paper"] == ["bmw320i", "escort", "mkz"]          # on some seed
    assert "on every seed: ['mkz'] (of 6 cases; seed 202: ['escort', 'mkz']; seed 203" in _paper_line("g", v)
    (one,) = summarize_family(rows[::2])["paper_like"].values()
    assert _paper_line("g", one) == "- g: cars meeting both paper figures: ['escort', 'mkz'] (of 3 cases)"
