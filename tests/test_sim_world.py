"""The world family: vehicles from CommonRoad's sets, world_params, the gateway's view of each car."""

from __future__ import annotations

import math

import pytest

from dbw_gateway.sim.params import SimParams, commonroad_parameters, commonroad_set
from dbw_gateway.sim.world import (
    ACTUATORS,
    COMMAND_RATES_HZ,
    PLANNERS,
    VEHICLES,
    gateway_vehicle_settings,
    planner_family,
    scenario_params,
    vehicle_params,
    world_params,
)

COMMONROAD = {"escort": 1, "bmw320i": 2, "vanagon": 3}


def test_contract_names():
    assert VEHICLES == ("mkz", "escort", "bmw320i", "vanagon")
    assert ACTUATORS == ("delay", "eps", "hydraulic")
    assert PLANNERS == ("pure_pursuit", "stanley")
    assert COMMAND_RATES_HZ == (20, 50, 100)


def test_defaults_are_the_original_simulator():
    assert world_params() == SimParams()
    assert world_params(vehicle="mkz", actuator="delay", planner="pure_pursuit", setting=0.45,
                        command_hz=20.0, delay_s=0.2) == SimParams()


@pytest.mark.parametrize("vehicle", sorted(COMMONROAD))
def test_commonroad_vehicles_carry_their_published_parameters(vehicle):
    """Wheelbase, mass, yaw inertia, CG position and size are CommonRoad's set (Althoff & Würsching 2020)."""
    published = commonroad_set(COMMONROAD[vehicle])
    v = vehicle_params(vehicle)
    cr = commonroad_parameters(v)
    assert v.wheelbase_m == pytest.approx(published.a + published.b)
    assert v.lf == pytest.approx(published.a) and v.lr == pytest.approx(published.b)
    assert v.mass_kg == published.m and v.width_m == published.w and v.length_m == published.l
    assert cr.I_z == published.I_z and cr.m == published.m and cr.a == published.a
    assert cr.tire.p_ky1 == published.tire.p_ky1
    assert v.front_overhang_m + v.rear_overhang_m == pytest.approx(v.length_m - v.wheelbase_m)
    # the rack's end stop matches the wheel range and the ratio, within CommonRoad's own bound
    assert v.road_angle_max_rad <= published.steering.max
    assert v.road_angle_max_rad == pytest.approx(min(v.sw_angle_max_rad / v.steer_ratio, published.steering.max))


def test_vehicles_differ_where_it_matters():
    cars = [vehicle_params(name) for name in VEHICLES]
    assert len({c.wheelbase_m for c in cars}) == 4 and len({c.mass_kg for c in cars}) == 4
    assert len({c.steer_ratio for c in cars}) == 4
    assert all(math.degrees(c.sw_angle_max_rad) <= 500.0 + 1e-9 for c in cars)     # the kit's SCMD range


def test_gateway_vehicle_settings():
    mkz = gateway_vehicle_settings("mkz")
    assert mkz == {"wheelbase_m": 2.85, "steer_ratio": 14.8, "sw_angle_max_deg": 470.0}
    van = gateway_vehicle_settings("vanagon")
    assert van["wheelbase_m"] == pytest.approx(vehicle_params("vanagon").wheelbase_m)
    assert van["steer_ratio"] == 19.0


def test_world_params_sets_each_axis():
    p = world_params(vehicle="escort", actuator="eps", planner="stanley", setting=2.0, command_hz=50.0,
                     delay_s=0.3, publish_lateral_error=True)
    assert p.vehicle.name == "escort" and p.ecu.actuator == "eps" and p.ecu.tau_s == 0.3
    assert p.planner.kind == "stanley" and p.planner.stanley_gain == 2.0
    assert p.planner.period_s == pytest.approx(0.02) and p.planner.publish_lateral_error
    assert p.ecu.position_loop.natural_freq_hz == 2.8
    assert world_params(planner="stanley").planner.stanley_gain == 1.0


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"vehicle": "tesla"}, "vehicle"), ({"actuator": "magic"}, "actuator"), ({"planner": "mpc"}, "planner"),
    ({"command_hz": 30.0}, "command rate"), ({"delay_s": -0.1}, "delay_s"), ({"setting": -1.0}, "setting")])
def test_world_params_rejects_unknown_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        world_params(**kwargs)


@pytest.mark.parametrize("planner", PLANNERS)
def test_planner_family_runs_from_lightly_to_well_damped(planner):
    family = planner_family(planner)
    assert len(family) >= 4
    # pure pursuit: longer look-ahead = better damped; Stanley: lower gain = better damped
    assert list(family) == sorted(family, reverse=(planner == "stanley"))
    assert world_params(planner=planner).planner in {
        world_params(planner=planner, setting=s).planner for s in family}


def test_dlc_lane_widths_follow_the_vehicle():
    assert scenario_params("vanagon", "dlc") == {"vehicle_width_m": vehicle_params("vanagon").width_m}
    assert scenario_params("mkz", "uturn") == {}
