"""Every vehicle × actuator closes the loop through the real gateway (pass-through) on the DLC at 30 km/h."""

from __future__ import annotations

import numpy as np
import pytest

from dbw_gateway.sim.plant import SimSettings
from dbw_gateway.sim.runner import run_lockstep
from dbw_gateway.sim.scenarios import get_scenario
from dbw_gateway.sim.world import ACTUATORS, VEHICLES, scenario_params, world_params

# A well-damped pure-pursuit look-ahead per actuator: the slower actuators add lag to the 0.2 s delay,
# so the default k = 0.45 s is lightly damped with them (docs/simulator.md, "The world family").
LOOKAHEAD_GAIN_S = {"delay": 0.45, "eps": 0.8, "hydraulic": 1.0}


@pytest.mark.parametrize("actuator", ACTUATORS)
@pytest.mark.parametrize("vehicle", VEHICLES)
def test_vehicle_and_actuator_complete_the_double_lane_change(vehicle, actuator):
    params = world_params(vehicle=vehicle, actuator=actuator, setting=LOOKAHEAD_GAIN_S[actuator])
    scenario = get_scenario("dlc", **scenario_params(vehicle, "dlc"))
    result = run_lockstep(scenario, SimSettings(seed=0, params=params))
    assert result.completed
    assert result.max_abs_lateral_error < 0.5                         # m, at the CG
    assert result.y.max() > 3.0                                        # it did change lanes
    assert np.all(result.ecu_enabled[result.t > 0.3] == 1.0)
    assert np.max(np.abs(result.road_angle)) <= params.vehicle.road_angle_max_rad + 1e-9
    if actuator != "delay":   # the report's torque is the motor's: it rises with the rack load
        assert np.max(np.abs(result.torque)) > 1.0


def test_stanley_completes_the_double_lane_change_with_eps():
    params = world_params(vehicle="bmw320i", actuator="eps", planner="stanley", setting=1.0, command_hz=50.0)
    result = run_lockstep(get_scenario("dlc", **scenario_params("bmw320i", "dlc")), SimSettings(params=params))
    assert result.completed and result.max_abs_lateral_error < 0.3
    assert result.lane_violations() == []
