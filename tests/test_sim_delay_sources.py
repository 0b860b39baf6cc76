"""The identified delay's offset, measured: the ideal world reads τ + one plant step, the ECU lag adds to it."""

from __future__ import annotations

import pytest

from dbw_gateway.sim.delay_sources import identify, variant_params
from dbw_gateway.sim.plant import SimSettings
from dbw_gateway.sim.runner import DEFAULT_CONFIG, run_lockstep
from dbw_gateway.sim.scenarios import get_scenario


def identified(tmp_path, name: str) -> dict[str, float]:
    params = variant_params(name)
    log = tmp_path / f"{name}.log"
    run_lockstep(get_scenario("dlc"), SimSettings(seed=0, params=params), log_path=log)
    return identify(log, DEFAULT_CONFIG, params.sensors.steering_period_s)


def test_ideal_world_reads_tau_plus_one_plant_step_and_the_lag_adds_its_group_delay(tmp_path):
    ideal = identified(tmp_path, "ideal")
    assert ideal["xcorr_s"] == pytest.approx(0.2 + 0.01, abs=0.001)      # a command acts over the next step
    lagged = identified(tmp_path, "ideal+lag")
    # the discrete lag's group delay (1 − α)/α·dt with α = 1 − e^(−dt/T), dt = T = 10 ms: 5.8 ms
    assert lagged["xcorr_s"] - ideal["xcorr_s"] == pytest.approx(0.0058, abs=0.0015)


def test_unknown_variant_is_refused():
    with pytest.raises(ValueError, match="unknown"):
        variant_params("ideal+wind")
