"""Planners: Stanley's steering law by hand, pure pursuit's geometry, command rates, PlannerStatus on CAN."""

from __future__ import annotations

import dataclasses
import math

import cantools
import numpy as np
import pytest

from dbw_gateway.sim.frames import SimCodec
from dbw_gateway.sim.params import PlannerParams, VehicleParams
from dbw_gateway.sim.path import ReferencePath
from dbw_gateway.sim.planner import PlannerNode, PurePursuit, Stanley, make_controller
from dbw_gateway.sim.plant import DEFAULT_DBC, SimSettings
from dbw_gateway.sim.runner import run_lockstep
from dbw_gateway.sim.scenarios import get_scenario
from dbw_gateway.sim.world import world_params

STRAIGHT = ReferencePath(np.arange(0.0, 200.0, 0.1), np.zeros(2000))


def stanley(**changes) -> Stanley:
    params = dataclasses.replace(PlannerParams(), kind="stanley", **changes)
    return Stanley(STRAIGHT, params, VehicleParams())


@pytest.mark.parametrize(("offset", "speed", "gain"), [(0.5, 8.0, 1.0), (-0.3, 8.0, 4.0), (1.0, 2.0, 0.5),
                                                       (0.2, 15.0, 2.0)])
def test_stanley_on_a_straight_offset_is_atan_of_gain_times_error_over_speed(offset, speed, gain):
    """Parallel to a straight path, `offset` m to its left, no yaw rate: δ = atan(k·(−e)/(k_soft + v))."""
    planner = stanley(stanley_gain=gain, stanley_softening_m_s=1.0)
    vehicle = VehicleParams()
    u2 = planner.command(50.0 - vehicle.lf, offset, 0.0, speed, 0.0)
    expected = math.atan(gain * -offset / (1.0 + speed))
    assert u2 == pytest.approx(vehicle.steer_ratio * expected, rel=1e-9)
    assert math.copysign(1.0, u2) == -math.copysign(1.0, offset)      # steers back towards the path


def test_stanley_heading_term_and_yaw_damping():
    """On the path, yawed by ψ: δ = −ψ (heading term) − k_d·(r − v·κ) (Hoffmann et al.'s yaw damping)."""
    vehicle = VehicleParams()
    planner = stanley(stanley_yaw_damping_s=0.3)
    yaw = 0.05
    x = 50.0 - vehicle.lf * math.cos(yaw)
    y = -vehicle.lf * math.sin(yaw)                  # front axle exactly on the line
    assert planner.command(x, y, yaw, 8.0, 0.0) == pytest.approx(vehicle.steer_ratio * -yaw, rel=1e-6)
    assert planner.command(x, y, yaw, 8.0, 0.2) == pytest.approx(vehicle.steer_ratio * (-yaw - 0.3 * 0.2),
                                                                  rel=1e-6)


def test_stanley_is_bounded_by_the_road_wheel_limit():
    vehicle = VehicleParams()
    u2 = stanley(stanley_gain=50.0).command(50.0, 5.0, 0.0, 1.0, 0.0)
    assert u2 == pytest.approx(-vehicle.road_angle_max_rad * vehicle.steer_ratio)


def test_pure_pursuit_on_a_straight_offset_matches_its_geometry():
    """Rear axle e m left of a straight, heading along it: α = atan2(−e, ld') and δ = atan(2L·sin α / ld')."""
    vehicle = VehicleParams()
    params = PlannerParams()
    planner = PurePursuit(STRAIGHT, params, vehicle)
    e, speed = 0.4, 8.0
    u2 = planner.command(50.0 + vehicle.lr, e, 0.0, speed)
    ld = params.lookahead_base_m + params.lookahead_gain_s * speed
    # the look-ahead point: the first path sample at least ld from the rear axle (0.1 m grid)
    dx = math.ceil(math.sqrt(ld ** 2 - e ** 2) / 0.1 - 1e-9) * 0.1
    alpha = math.atan2(-e, dx)
    expected = math.atan2(2 * vehicle.wheelbase_m * math.sin(alpha), math.hypot(dx, e))
    assert u2 == pytest.approx(vehicle.steer_ratio * expected, rel=1e-3)


def test_make_controller_names_the_planners():
    assert isinstance(make_controller(STRAIGHT, PlannerParams(), VehicleParams()), PurePursuit)
    assert isinstance(make_controller(STRAIGHT, PlannerParams(kind="stanley"), VehicleParams()), Stanley)
    with pytest.raises(ValueError, match="unknown"):
        make_controller(STRAIGHT, PlannerParams(kind="mpc"), VehicleParams())


def test_planner_status_frame_encodes_its_own_errors_with_the_dbc():
    codec = SimCodec(DEFAULT_DBC)
    params = dataclasses.replace(PlannerParams(), publish_lateral_error=True)
    node = PlannerNode(PurePursuit(STRAIGHT, params, VehicleParams()), codec)
    db = cantools.database.load_file(str(DEFAULT_DBC))
    frames = [node.status_frame(0.05 * k, 30.0, 0.25, -0.02) for k in range(3)]
    assert {f.arbitration_id for f in frames} == {0x2F0}
    decoded = [db.decode_message(f.arbitration_id, bytes(f.data)) for f in frames]
    assert decoded[0]["LAT_ERR"] == pytest.approx(0.25, abs=0.0005)        # + = car left of the path
    assert decoded[0]["HEADING_ERR"] == pytest.approx(-0.02, abs=0.00005)
    assert [d["COUNT"] for d in decoded] == [0, 1, 2]


@pytest.mark.parametrize("hz", [20, 50, 100])
def test_command_rate_sets_the_planner_period_and_status_follows_it(hz):
    params = world_params(command_hz=float(hz), publish_lateral_error=True)
    result = run_lockstep(get_scenario("dlc"), SimSettings(params=params, max_duration_s=2.0))
    commands = result.frames["planner_sent"] / 2        # one command and one PlannerStatus per cycle
    assert commands == pytest.approx(2.0 * hz + 1, abs=1)
    assert result.frames["ecu_received"] == commands


def test_planner_status_is_on_the_planner_bus_and_matches_the_ground_truth(tmp_path):
    """The logged PlannerStatus frames carry the CG's lateral error of that instant (ground truth)."""
    import can

    params = world_params(publish_lateral_error=True)
    log = tmp_path / "status.blf"
    result = run_lockstep(get_scenario("dlc"), SimSettings(params=params, max_duration_s=12.0), log_path=log)
    db = cantools.database.load_file(str(DEFAULT_DBC))
    status = [(m.timestamp, db.decode_message(m.arbitration_id, bytes(m.data)))
              for m in can.LogReader(str(log)) if m.arbitration_id == 0x2F0]
    assert len(status) == result.frames["planner_sent"] // 2
    assert max(abs(values["LAT_ERR"]) for _, values in status) > 0.05
    for t, values in status[::10]:
        k = int(round(t / 0.01))
        assert values["LAT_ERR"] == pytest.approx(result.lateral_error[k], abs=0.0011)
