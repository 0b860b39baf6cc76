"""Closed-loop evaluation through the real gateway loop (issue 5).

The seed of the end-to-end check (7) was chosen before any run on it was looked at; it is not one of
the tuning seeds (101-105) the gains were chosen on.
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from dbw_gateway.adaptation import AdaptationSettings
from dbw_gateway.config import load_config
from dbw_gateway.evaluate import protocol
from dbw_gateway.evaluate.runner import Case, Variant, run_variant
from dbw_gateway.evaluate.verdict import VERDICTS
from tests.conftest import DEFAULT_CONFIG, REPO

MODEL = REPO / "models" / "tdnn_default.onnx"
PRECHOSEN_SEED = 7


def cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dbw_gateway.cli", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=300)


def test_compensated_dlc_beats_the_original_on_a_prechosen_seed():
    case = Case(scenario="dlc", speed_kmh=30.0, delay_s=0.2, seed=PRECHOSEN_SEED,
                lookahead_gain_s=protocol.RULE_LOOKAHEAD_GAIN_S)
    # The full correction from the first cycle (no gain adaptation, g = 1): what the paper measured.
    base = replace(load_config(DEFAULT_CONFIG, validate_model=False), adaptation=AdaptationSettings(enabled=False))
    original = run_variant(case, Variant("original"), DEFAULT_CONFIG, base)
    optimized = run_variant(case, Variant("tdnn", MODEL), DEFAULT_CONFIG, base)
    assert original.result.completed and optimized.result.completed
    assert optimized.metrics.max_abs_lateral_error_m < original.metrics.max_abs_lateral_error_m
    # the original really ran in pass-through, the optimized one really compensated
    assert set(original.metrics.mode_time_s) == {"passthrough"}
    assert optimized.metrics.mode_time_s.get("PI", 0) + optimized.metrics.mode_time_s.get("PD", 0) > \
        0.8 * optimized.result.duration_s
    # same seed, same planner, same plant: the runs start identically
    assert original.result.x[0] == optimized.result.x[0]


def test_headline_command_writes_the_report(tmp_path):
    out = tmp_path / "report"
    proc = cli("evaluate", "headline", "--variants", "original,tdnn,lead", "--seeds", str(PRECHOSEN_SEED),
               "--lookahead", "0.3", "--warmup-s", "20", "-o", str(out), "--no-progress", "-j", "1", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "metrics.json").read_text())
    assert {r["variant"] for r in data["rows"]} == {"original", "tdnn", "lead"}
    assert data["headline"]["variant"] == "tdnn"
    # the paper's pairing is the headline row's per-seed improvement, both at the rule's k
    paper = data["pairings"]["paper"]
    assert (paper["k_original"], paper["k_compensated"]) == (0.3, 0.3)
    assert paper["max_abs_lateral_error_m_improvement_pct"] == data["headline"]["max_abs_lateral_error_m_improvement_pct"]
    assert data["warmup"]["duration_s"] > 0 and (out / "warmup_g.png").stat().st_size > 0
    for name in ("path.png", "steering.png", "error.png", "summary.md"):
        assert (out / name).stat().st_size > 0
    summary = (out / "summary.md").read_text()
    assert "All gateways at the rule's look-ahead" in summary and "u1 applied [% of cycles]" in summary
    assert "max path-tracking error improvement" in proc.stdout


def test_sweep_command_classifies_each_case(tmp_path):
    out = tmp_path / "sweep"
    proc = cli("evaluate", "sweep", "--variants", "original,tdnn", "--scenarios", "straight", "--speeds", "30",
               "--delays", "0.2", "--dynamics", "st", "--seeds", str(PRECHOSEN_SEED), "--warmup-s", "20", "-o", str(out),
               "--no-progress", "-j", "1", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "sweep.json").read_text())
    (row,) = data["rows"]
    assert row["variant"] == "tdnn" and row["verdict"] in VERDICTS
    # the figure: one cell per speed x delay, coloured by that verdict, linked from the summary
    assert (out / "sweep.png").stat().st_size > 0 and data["figure"].endswith("sweep.png")
    assert "![sweep](sweep.png)" in (out / "summary.md").read_text()


def test_tuning_refuses_evaluation_seeds(tmp_path):
    proc = cli("evaluate", "tune", "--seeds", "1,101", "-o", str(tmp_path / "t"), cwd=tmp_path)
    assert proc.returncode == 2
    assert "evaluation seeds" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_unknown_variant_is_one_line(tmp_path):
    proc = cli("evaluate", "headline", "--variants", "original,magic", "-o", str(tmp_path / "r"), cwd=tmp_path)
    assert proc.returncode == 2
    assert "--variants: 'magic' unknown" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.slow
def test_demo_prints_the_headline_and_writes_figures(tmp_path):
    proc = cli("demo", "-o", str(tmp_path / "demo"), "--warmup-s", "30", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "original" in proc.stdout and "optimized" in proc.stdout
    assert "paper 44.4 %" in proc.stdout
    assert "learned gain g after the warm-up" in proc.stdout
    assert "paper's pairing (both at the rule's k)" in proc.stdout and "each side at its own best k" in proc.stdout
    assert (tmp_path / "demo" / "path.png").is_file() and (tmp_path / "demo" / "warmup_g.png").is_file()
    # the summary's table rows are each there once (the rule's k is in the planner-family table only)
    rows = [line for line in (tmp_path / "demo" / "summary.md").read_text().splitlines()
            if line.startswith("| 0.") or line.startswith("| 1.")]
    assert rows and len(rows) == len(set(rows))


def test_hard_braking_into_the_u_turn_fades_the_correction_out():
    """The U-turn approached at 45 km/h (the sweep case the speed-change schedule is for), seed 7."""
    case = Case(scenario="uturn", speed_kmh=45.0, delay_s=0.1, seed=PRECHOSEN_SEED, lookahead_gain_s=0.7)
    original = run_variant(case, Variant("original"), DEFAULT_CONFIG)
    optimized = run_variant(case, Variant("tdnn", MODEL), DEFAULT_CONFIG)
    assert original.result.completed and optimized.result.completed
    records = optimized.records
    braking = [r for r in records if r["accel"] is not None and r["accel"] <= -1.5]
    assert len(braking) >= 10, "the car brakes hard for at least 0.5 s on the approach"
    assert all(r["gain"] == 0.0 and r["u1"] == 0.0 for r in braking)
    assert all(r["reason"] == "" or r["u1"] == 0.0 for r in records)
    gains = [r["gain"] for r in records]
    assert optimized.metrics.mean_gain == pytest.approx(sum(gains) / len(gains)) and optimized.metrics.mean_gain < 0.5
    assert optimized.metrics.max_abs_lateral_error_m <= \
        (1.0 + protocol.MATERIALLY_WORSE_PCT / 100.0) * original.metrics.max_abs_lateral_error_m


def test_drives_command_reports_a_held_out_road(tmp_path):
    out = tmp_path / "drives"
    proc = cli("evaluate", "drives", "--variants", "original,tdnn", "--roads", "21", "--lookahead", "0.3",
               "--seeds", str(PRECHOSEN_SEED), "--warmup-s", "20", "-o", str(out), "--no-progress", "-j", "2",
               cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    data = json.loads((out / "drives.json").read_text())
    (row,) = data["rows"]
    assert (row["variant"], row["road_seed"], row["lookahead_gain_s"]) == ("tdnn", 21, 0.3)
    assert row["verdict"] in VERDICTS and row["completed"]
    (agg,) = data["aggregate"]
    assert agg["mean_max_e_pct"] == pytest.approx(row["max_abs_lateral_error_m_improvement_of_mean_pct"])
    assert "Held-out drives" in (out / "summary.md").read_text()
    assert (out / "family.png").stat().st_size > 0


def test_drives_refuse_tuning_seeds(tmp_path):
    proc = cli("evaluate", "drives", "--seeds", "101", "-o", str(tmp_path / "d"), cwd=tmp_path)
    assert proc.returncode == 2
    assert "tuning seeds" in proc.stderr and "Traceback" not in proc.stderr


def test_road_seed_picks_the_generated_road():
    from dbw_gateway.evaluate.runner import sim_inputs

    a, _ = sim_inputs(Case(scenario="rich", road_seed=21), DEFAULT_CONFIG)
    b, _ = sim_inputs(Case(scenario="rich", road_seed=22), DEFAULT_CONFIG)
    assert a.params["seed"] == 21 and b.params["seed"] == 22
    assert a.path.length != b.path.length


def test_accel_band_tuning_picks_the_least_restrictive_admissible_band(monkeypatch):
    """The selection rule of `evaluate tune`'s speed-change step, on one sweep case and one tuning seed."""
    from dbw_gateway.config import load_config
    from dbw_gateway.evaluate import tuning

    monkeypatch.setattr(protocol, "SWEEP_SPEEDS_KMH", (45.0,))
    monkeypatch.setattr(protocol, "SWEEP_DELAYS_S", (0.1,))
    monkeypatch.setattr(protocol, "SWEEP_DYNAMICS", ("st",))
    monkeypatch.setattr(protocol, "SWEEP_SCENARIOS", ("uturn",))
    monkeypatch.setattr(tuning, "ACCEL_SCHEDULE_CANDIDATES_M_S2", (None, (0.5, 1.5)))
    base = load_config(DEFAULT_CONFIG)
    result = tuning.tune_accel_schedule(DEFAULT_CONFIG, base, [15.0, 25.0, 30.0, 40.0], (101,), 2, False)
    none, band = result["candidates"]
    assert none["accel_band_m_s2"] is None and band["accel_band_m_s2"] == [0.5, 1.5]
    assert list(none["max_e_improvement_pct"]) == ["uturn 45 km/h tau=0.1 st"]
    admissible = [c for c in result["candidates"] if c["worst_pct"] >= -tuning.ACCEL_SCHEDULE_MARGIN_PCT]
    assert result["chosen"] == (admissible[0] if admissible else None)
    # the band can only take correction away: it is never worse than no band by more than noise
    assert band["worst_pct"] >= none["worst_pct"] - 0.5


def test_gains_stage_tunes_the_full_correction_and_reports_the_grid(monkeypatch, tmp_path):
    """`evaluate tune --stage gains` on a one-point grid and one tuning seed: the variant runs at g = 1
    (adaptation off, so u1 is applied from the first cycle) and the report names the choice."""
    from dbw_gateway.evaluate import tuning
    from dbw_gateway.evaluate.runner import variant_config

    base = load_config(DEFAULT_CONFIG)
    assert base.adaptation.enabled                       # the shipped config adapts g ...
    tuned = variant_config(base, Variant("x", base.model.path, kp=0.5, full_gain=True))
    assert not tuned.adaptation.enabled and tuned.compensator.kp == 0.5   # ... the tuning does not
    monkeypatch.setattr(tuning, "KP_GRID", (0.6,))
    monkeypatch.setattr(tuning, "KI_GRID", (0.0,))
    monkeypatch.setattr(tuning, "KD_GRID", (0.0,))
    data = tuning.run_tuning(config_path=DEFAULT_CONFIG, base=base, out_dir=tmp_path, jobs=2, progress=False,
                             baselines_dir=None, variants=None, seeds=(101,), quiet=True, stage="gains")
    chosen = data["gains"]["chosen"]
    assert (chosen["kp"], chosen["ki"], chosen["kd"]) == (0.6, 0.0, 0.0)
    assert data["gains"]["lookahead_gain_s"] == protocol.RULE_LOOKAHEAD_GAIN_S
    assert chosen["dlc_max_e_pct"] > 20.0             # applied from the first cycle: g = 1, not 0
    summary = (tmp_path / "summary.md").read_text()
    assert "Chosen: kp = 0.6, ki = 0.0, kd = 0.0" in summary
    assert json.loads((tmp_path / "tuning.json").read_text())["stage"] == "gains"


def test_headline_summary_renders_the_committed_report_without_changing_its_data():
    """render_summary on reports/headline's metrics: every compensated row shows its u1 share, and
    the data it was given (what metrics.json holds) is left as it was."""
    from dbw_gateway.evaluate.headline import render_summary

    data = json.loads((REPO / "reports" / "headline" / "metrics.json").read_text())
    before = json.dumps(data, sort_keys=True)
    text = render_summary(data)
    assert json.dumps(data, sort_keys=True) == before
    assert "u1 applied [% of cycles]" in text
    tdnn = next(r for r in data["rows"] if r["variant"] == "tdnn")
    assert f"| {100 * tdnn['applied_share']:.0f} |" in text
