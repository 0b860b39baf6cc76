"""Vehicle dynamics: steady-state cornering against the linear bicycle model, bounds, grade, speed control."""

from __future__ import annotations

import math

import pytest

from dbw_gateway.sim.params import G, SpeedControlParams, VehicleParams, commonroad_parameters
from dbw_gateway.sim.vehicle import VehicleModel

DT = 0.01


def linear_bicycle_understeer_gradient(vehicle: VehicleParams) -> float:
    """K (rad per m/s²) of the linear bicycle model with the axle cornering stiffnesses the CommonRoad
    single-track model uses: C_α = μ · C_S · F_z, C_S = −p_ky1/p_dy1, F_z the static axle load."""
    p = commonroad_parameters(vehicle)
    mu = p.tire.p_dy1
    c_s = -p.tire.p_ky1 / p.tire.p_dy1
    wheelbase = p.a + p.b
    c_front = mu * c_s * p.m * G * p.b / wheelbase
    c_rear = mu * c_s * p.m * G * p.a / wheelbase
    return p.m / wheelbase * (p.b / c_front - p.a / c_rear)


def settle(model: str, speed: float, road_angle: float, seconds: float = 12.0) -> VehicleModel:
    car = VehicleModel(VehicleParams(), SpeedControlParams(), model)
    car.reset(0.0, 0.0, 0.0, speed)
    for _ in range(int(seconds / DT)):
        car.step(road_angle, speed, 0.0, DT)
    return car


# Steady state: δ = L/R + K·a_y. Tolerance on the yaw rate: 2 % for the single-track model (same
# equations, only the small load transfer from the drag-compensating acceleration differs), 5 % for
# the multi-body model (roll, load transfer, Pacejka tyres and compliance that the linear model lacks).
@pytest.mark.parametrize(("model", "tolerance"), [("st", 0.02), ("mb", 0.05)])
@pytest.mark.parametrize(("speed", "road_angle"), [(10.0, 0.02), (10.0, 0.04), (15.0, 0.03), (20.0, 0.02)])
def test_steady_state_cornering_matches_the_linear_bicycle_model(model, tolerance, speed, road_angle):
    vehicle = VehicleParams()
    k_us = linear_bicycle_understeer_gradient(vehicle)
    # linear model: r = v·δ / (L + K·v²)
    expected_yaw_rate = speed * road_angle / (vehicle.wheelbase_m + k_us * speed ** 2)
    car = settle(model, speed, road_angle, seconds=12.0 if model == "st" else 8.0)
    assert car.out.speed == pytest.approx(speed, abs=0.05)
    assert car.out.yaw_rate == pytest.approx(expected_yaw_rate, rel=tolerance)
    assert car.out.lat_accel == pytest.approx(speed * expected_yaw_rate, rel=tolerance + 0.01)


def test_front_wheel_angle_is_bounded():
    car = settle("st", 8.0, 1.0, seconds=1.0)
    assert abs(car.out.road_angle) <= 0.4 + 1e-9
    assert car.out.road_angle == pytest.approx(0.4, abs=1e-6)


@pytest.mark.parametrize("model", ["st", "mb"])
def test_speed_controller_holds_speed_on_a_grade(model):
    """The controller does not know the grade: the car sags on the hill, then the integrator recovers."""
    car = VehicleModel(VehicleParams(), SpeedControlParams(), model)
    car.reset(0.0, 0.0, 0.0, 8.0)
    lowest = 8.0
    for _ in range(int(20.0 / DT)):
        car.step(0.0, 8.0, 0.06, DT)
        lowest = min(lowest, car.out.speed)
    assert lowest < 8.0 - 0.2
    assert car.out.speed == pytest.approx(8.0, abs=0.05)


def test_grade_acts_on_the_longitudinal_dynamics():
    """Without throttle (target speed 0 is clipped by the decel limit, so coast instead) a hill slows the car."""
    vehicle = VehicleParams()
    flat = VehicleModel(vehicle, SpeedControlParams(kp=0.0, ki=0.0, accel_max_m_s2=0.0, decel_max_m_s2=0.0), "st")
    hill = VehicleModel(vehicle, SpeedControlParams(kp=0.0, ki=0.0, accel_max_m_s2=0.0, decel_max_m_s2=0.0), "st")
    flat.reset(0.0, 0.0, 0.0, 10.0)
    hill.reset(0.0, 0.0, 0.0, 10.0)
    for _ in range(200):
        flat.step(0.0, 10.0, 0.0, DT)
        hill.step(0.0, 10.0, 0.08, DT)
    # 2 s on 8 %: g·sin(atan 0.08) ≈ 0.78 m/s² more deceleration than on the flat
    extra = flat.out.speed - hill.out.speed
    assert extra == pytest.approx(2.0 * G * math.sin(math.atan(0.08)), rel=0.03)


def test_unknown_model_is_refused():
    with pytest.raises(ValueError, match="unknown"):
        VehicleModel(VehicleParams(), SpeedControlParams(), "ks")


@pytest.mark.parametrize("model", ["st", "mb"])
def test_wheel_speeds_and_roll_follow_iso_axes_in_a_left_turn(model):
    """y left, z up: in a left turn the left (inner) wheels turn slower and the body rolls to the right."""
    car = VehicleModel(VehicleParams(), SpeedControlParams(), model)
    car.reset(0.0, 0.0, 0.0, 8.0)
    roll_rates = []
    for _ in range(300):
        car.step(0.1, 8.0, 0.0, DT)
        roll_rates.append(car.out.roll_rate)
    fl, fr, rl, rr = car.out.wheel_speeds
    assert car.out.yaw_rate > 0.2 and car.out.y > 0
    assert fl < fr and rl < rr
    assert rr == pytest.approx(car.out.speed / VehicleParams().wheel_radius_m * 1.03, rel=0.05)
    if model == "mb":
        # turn-in: the largest roll rate is the body rolling right (positive), settling rolled right
        assert max(roll_rates, key=abs) > 0.1
        assert -car.state[6] > 0.01   # CommonRoad's own (mirrored) roll angle


@pytest.mark.parametrize("vehicle", ["escort", "bmw320i", "vanagon"])
@pytest.mark.parametrize(("speed", "road_angle"), [(10.0, 0.03), (15.0, 0.02)])
def test_each_commonroad_vehicle_corners_as_its_linear_bicycle_model(vehicle, speed, road_angle):
    """r = v·δ/(L + K·v²) with each car's own wheelbase, CG and mass (hand-computed K, see above)."""
    from dbw_gateway.sim.world import vehicle_params

    params = vehicle_params(vehicle)
    k_us = linear_bicycle_understeer_gradient(params)
    expected = speed * road_angle / (params.wheelbase_m + k_us * speed ** 2)
    car = VehicleModel(params, SpeedControlParams(), "st")
    car.reset(0.0, 0.0, 0.0, speed)
    for _ in range(int(12.0 / DT)):
        car.step(road_angle, speed, 0.0, DT)
    assert car.out.yaw_rate == pytest.approx(expected, rel=0.02)
    # the shorter wheelbase turns tighter than the MKZ at the same road-wheel angle
    assert car.out.yaw_rate > speed * road_angle / (VehicleParams().wheelbase_m + k_us * speed ** 2)


@pytest.mark.parametrize("vehicle", ["escort", "vanagon"])
def test_each_vehicle_runs_the_multibody_model(vehicle):
    from dbw_gateway.sim.world import vehicle_params

    car = VehicleModel(vehicle_params(vehicle), SpeedControlParams(), "mb")
    car.reset(0.0, 0.0, 0.0, 10.0)
    for _ in range(int(4.0 / DT)):
        car.step(0.03, 10.0, 0.0, DT)
    assert math.isfinite(car.out.yaw_rate) and car.out.yaw_rate > 0.05
    assert car.out.speed == pytest.approx(10.0, abs=0.3)
