"""The guard and the gain adaptation in the real lockstep simulator, through the real gateway loop.

Each drive is a lockstep run (simulated time); several drives in one gateway core share its learned
state, the clock shifted so that time never goes back (as on a car that parks between drives).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from dbw_gateway.adaptation import AdaptationSettings
from dbw_gateway.config import load_config
from dbw_gateway.evaluate.metrics import run_metrics
from dbw_gateway.evaluate.runner import Case, RecordCollector, Variant, sim_inputs, variant_config
from dbw_gateway.guard import (
    DEFAULT_HALF_PERIOD_MAX_S,
    SWING_AMPLITUDE_MIN_RAD,
    SWING_HYSTERESIS_RAD,
    GuardSettings,
    SwingTracker,
)
from dbw_gateway.loop import GatewayLoop
from dbw_gateway.wiring import build_wiring
from tests.conftest import DEFAULT_CONFIG, REPO

MODEL = REPO / "models" / "tdnn_default.onnx"
# A seed chosen before looking at any run on it (not a tuning seed 101-105, not an evaluation seed 1-5).
SEED = 7


ADAPT = AdaptationSettings()
GUARD = GuardSettings()


def _config(*, kp: float | None = None, adaptation: AdaptationSettings = ADAPT, guard: GuardSettings = GUARD):
    base = load_config(DEFAULT_CONFIG, validate_model=False)
    config = variant_config(base, Variant("tdnn", MODEL, kp=kp))
    return replace(config, adaptation=adaptation, guard=guard)


def _drive(case: Case, config, wiring, offset: float = 0.0):
    from dbw_gateway.sim.runner import run_lockstep

    collector = RecordCollector()

    def factory(planner_bus, vehicle_bus, clock):
        return GatewayLoop(config, None, planner_bus, vehicle_bus, telemetry=collector,
                           clock=lambda: clock() + offset, wiring=wiring)

    scenario, settings = sim_inputs(case, Path(DEFAULT_CONFIG))
    result = run_lockstep(scenario, settings, gateway_factory=factory)
    return result, collector.records


def _drives(case: Case, n: int):
    """`n` drives of `case` in one gateway core (adaptation and guard on); (wiring, last result, records)."""
    config = _config()
    wiring = build_wiring(config)
    offset = 0.0
    for _ in range(n):
        result, records = _drive(case, config, wiring, offset)
        offset += float(result.t[-1]) + 5.0
    return wiring, result, records


def _original(case: Case):
    base = load_config(DEFAULT_CONFIG, validate_model=False)
    config = variant_config(base, Variant("original"))
    return _drive(case, config, build_wiring(config))


def _first_fast_swing(records) -> float | None:
    """Time of the first completed swing of u2 of at least 8° within 0.8 s."""
    tracker = SwingTracker(SWING_HYSTERESIS_RAD)
    for r in records:
        swing = tracker.update(r["t"], r["u2"])
        if swing is not None and swing[0] >= SWING_AMPLITUDE_MIN_RAD and swing[1] <= DEFAULT_HALF_PERIOD_MAX_S:
            return float(r["t"])
    return None


def test_the_guard_drops_an_over_correcting_gateway_to_pass_through_and_sends_u2_exactly():
    # kp = 1.5 on the 0.2 s actuator: the correction makes the loop oscillate at ≈ 1 Hz.
    case = Case(scenario="dlc", speed_kmh=30.0, delay_s=0.2, seed=SEED, lookahead_gain_s=0.45)
    fixed = AdaptationSettings(enabled=False)                       # g = 1 from the first cycle
    unguarded = _config(kp=1.5, adaptation=fixed, guard=GuardSettings(enabled=False))
    result_free, records_free = _drive(case, unguarded, build_wiring(unguarded))
    guarded = _config(kp=1.5, adaptation=fixed)
    result, records = _drive(case, guarded, build_wiring(guarded))
    reasons = [r["reason"] for r in records]
    assert "unstable" in reasons
    first = reasons.index("unstable")
    # While latched the command at the ECU is the planner's own, exactly.
    latched = [r for r in records if r["reason"] == "unstable"]
    assert latched and all(r["u"] == r["u2"] and r["u1"] == 0.0 for r in latched)
    # Within one swing: the unguarded run's oscillation (half-period ≈ 0.35 s) first swings u2 by
    # 8° (SWING_AMPLITUDE_MIN_RAD) at `onset`; the latch follows within about one swing of the
    # fourth such swing (the sustained-oscillation rule) or earlier.
    onset = _first_fast_swing(records_free)
    assert onset is not None and records[first]["t"] - onset <= 4 * 0.4 + 0.5
    free = run_metrics(result_free, records_free)
    ours = run_metrics(result, records)
    assert ours.rms_sw_rate_rad_s < free.rms_sw_rate_rad_s


def test_adaptation_learns_full_gain_where_the_delay_makes_the_planner_oscillate():
    # The paper's case (lightly damped pure pursuit, DLC at 30 km/h, τ = 0.2 s), no lateral-error role:
    # the baseline oscillates (four 15 s windows at g = 0, pooled), g rises by 0.5 a window: at 1
    # within the fifth drive (a DLC is about 20 s of eligible driving), kept while no harm shows.
    case = Case(scenario="dlc", speed_kmh=30.0, delay_s=0.2, seed=SEED, lookahead_gain_s=0.3)
    wiring, result, records = _drives(case, 6)
    sup = wiring.core.supervisor
    assert sup.gain == 1.0 and sup.reason.startswith("oscillation")
    assert records[0]["g"] == 1.0 and records[-1]["g"] == 1.0
    original, original_records = _original(case)
    ours = run_metrics(result, records)
    base = run_metrics(original, original_records)
    assert ours.max_abs_lateral_error_m < 0.7 * base.max_abs_lateral_error_m


def test_adaptation_stays_out_where_the_planner_is_calm_and_sends_u2():
    # A well-damped planner (k = 0.6 s: compensation makes its corner cutting worse) and no
    # lateral-error role: nothing the gateway sees says the correction helps, so g stays 0.
    case = Case(scenario="dlc", speed_kmh=30.0, delay_s=0.2, seed=SEED, lookahead_gain_s=0.6)
    wiring, result, records = _drives(case, 4)    # the baseline's four windows, then the decision
    assert wiring.core.supervisor.gain == 0.0
    assert {r["g"] for r in records} == {0.0}
    assert all(r["u"] == r["u2"] for r in records if r["u2"] is not None)
    assert wiring.core.supervisor.reason == "calm"


@pytest.mark.parametrize("k", [0.3])
def test_records_carry_g_and_its_reason(k):
    case = Case(scenario="dlc", speed_kmh=30.0, delay_s=0.2, seed=SEED, lookahead_gain_s=k)
    config = _config()
    _, records = _drive(case, config, build_wiring(config))
    assert all(0.0 <= r["g"] <= 1.0 and isinstance(r["g_reason"], str) for r in records)
    assert records[0]["g"] == 0.0 and records[0]["g_reason"] == "baseline"



def _lateral_config(tmp_path: Path):
    """The repository's config with the planner's lateral error (PlannerStatus.LAT_ERR) as a role."""
    import yaml

    data = yaml.safe_load(Path(DEFAULT_CONFIG).read_text())
    data["dbc"] = str(REPO / "dbc" / "dbw_steering.dbc")
    data["model"] = {"path": str(MODEL), "sha256": None}
    data["roles"]["planner_lateral_error"] = {"message": "PlannerStatus", "signal": "LAT_ERR"}
    path = tmp_path / "gateway.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.mark.parametrize("k, expect_up", [(0.3, True), (0.6, False)])
def test_with_the_planners_lateral_error_g_follows_what_the_delay_explains(tmp_path, k, expect_up):
    # The planner publishes its own lateral error (contract B). Lightly damped (k = 0.3 s): the delay
    # explains the error, g rises. Well damped (k = 0.6 s): the delay holds the corner cutting back,
    # g stays near 0 and the path is not worse than the original's by more than 5 %.
    path = _lateral_config(tmp_path)
    base = load_config(path, validate_model=False)
    config = variant_config(base, Variant("tdnn", MODEL))
    case = Case(scenario="dlc", speed_kmh=30.0, delay_s=0.2, seed=SEED, lookahead_gain_s=k,
                publish_lateral_error=True)
    wiring = build_wiring(config)
    offset = 0.0
    for _ in range(3):
        result, records = _drive_with(case, config, wiring, path, offset)
        offset += float(result.t[-1]) + 5.0
    sup = wiring.core.supervisor
    assert sup.reason.startswith("lateral")
    original_cfg = variant_config(base, Variant("original"))
    original, original_records = _drive_with(case, original_cfg, build_wiring(original_cfg), path)
    ours, theirs = run_metrics(result, records), run_metrics(original, original_records)
    if expect_up:
        assert sup.gain >= 0.75
        assert ours.max_abs_lateral_error_m < 0.6 * theirs.max_abs_lateral_error_m
    else:
        assert sup.gain <= 0.25
        assert ours.max_abs_lateral_error_m <= 1.05 * theirs.max_abs_lateral_error_m


def _drive_with(case: Case, config, wiring, config_path: Path, offset: float = 0.0):
    from dbw_gateway.sim.runner import run_lockstep

    collector = RecordCollector()

    def factory(planner_bus, vehicle_bus, clock):
        return GatewayLoop(config, None, planner_bus, vehicle_bus, telemetry=collector,
                           clock=lambda: clock() + offset, wiring=wiring)

    scenario, settings = sim_inputs(case, config_path)
    return run_lockstep(scenario, settings, gateway_factory=factory), collector.records
