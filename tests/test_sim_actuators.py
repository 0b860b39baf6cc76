"""Position-loop steering actuators (EPS, hydraulic) against their designed second-order response."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dbw_gateway.sim.actuators import PositionLoop
from dbw_gateway.sim.ecu import SteeringEcu
from dbw_gateway.sim.params import EcuParams
from dbw_gateway.sim.world import VEHICLES, actuator_params, vehicle_params

DT = 0.01
STEP = math.radians(10.0)     # small enough to stay clear of the torque and rate limits


def step_response(params, vehicle: str, amplitude: float = STEP, seconds: float = 2.0,
                  lat_accel: float = 0.0) -> tuple[np.ndarray, np.ndarray, PositionLoop]:
    """(t, θ/amplitude) after a target step at t = 0 from rest (no delay: the loop alone)."""
    loop = PositionLoop(params, vehicle_params(vehicle), DT)
    loop.step(0.0, 100.0, lat_accel, 0.0)
    angles = []
    for _ in range(int(seconds / DT)):
        loop.step(amplitude, 100.0, lat_accel, 0.0)
        angles.append(loop.angle)
    return (np.arange(len(angles)) + 1) * DT, np.array(angles) / amplitude, loop


def rise_time(t: np.ndarray, y: np.ndarray) -> float:
    """10–90 % rise time, linearly interpolated between samples."""
    def crossing(level: float) -> float:
        i = int(np.argmax(y >= level))
        return float(np.interp(level, [y[i - 1], y[i]], [t[i - 1], t[i]]))
    return crossing(0.9) - crossing(0.1)


def second_order_step(t: np.ndarray, wn: float, zeta: float) -> np.ndarray:
    """Closed form of ωn²/(s² + 2ζωn s + ωn²) for a unit step, ζ < 1."""
    wd = wn * math.sqrt(1.0 - zeta ** 2)
    return 1.0 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1.0 - zeta ** 2) * np.sin(wd * t))


@pytest.mark.parametrize("actuator", ["eps", "hydraulic"])
@pytest.mark.parametrize("vehicle", VEHICLES)
def test_ideal_loop_is_the_designed_second_order_response(vehicle, actuator):
    """Without friction the reference response is ωn²/(s² + 2ζωn s + ωn²) (the set-point weight
    cancels the integrator's pole): pointwise, in overshoot exp(−πζ/√(1−ζ²)) and in peak time π/ωd."""
    params = dataclasses.replace(actuator_params(vehicle, actuator), friction_nm=0.0, rate_max_rad_s=1e3)
    t, y, _ = step_response(params, vehicle)
    wn, zeta = params.omega_n, params.damping_ratio
    np.testing.assert_allclose(y, second_order_step(t, wn, zeta), atol=0.01)
    overshoot = math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta ** 2))
    assert y.max() - 1.0 == pytest.approx(overshoot, abs=0.003)
    assert t[np.argmax(y)] == pytest.approx(math.pi / (wn * math.sqrt(1.0 - zeta ** 2)), abs=DT + 0.005)


@pytest.mark.parametrize("vehicle", VEHICLES)
def test_eps_step_response_with_friction_is_in_the_designed_band(vehicle):
    """The full EPS (friction, integrator): 0.1–0.3 s rise time, overshoot ≤ 10 %, no steady error."""
    t, y, _ = step_response(actuator_params(vehicle, "eps"), vehicle)
    assert 0.1 <= rise_time(t, y) <= 0.3
    assert y.max() - 1.0 <= 0.10
    assert y[-1] == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize("vehicle", VEHICLES)
def test_hydraulic_is_slower_than_eps_and_has_more_friction(vehicle):
    eps, hydraulic = actuator_params(vehicle, "eps"), actuator_params(vehicle, "hydraulic")
    t, y_eps, _ = step_response(eps, vehicle)
    _, y_hyd, _ = step_response(hydraulic, vehicle)
    assert rise_time(t, y_hyd) > 1.5 * rise_time(t, y_eps)
    assert hydraulic.friction_nm > eps.friction_nm
    assert hydraulic.rate_max_rad_s < eps.rate_max_rad_s
    assert y_hyd[-1] == pytest.approx(1.0, abs=0.02)


def test_rack_load_is_rejected_by_the_integrator_and_shows_in_the_motor_torque():
    """A steady lateral acceleration loads the rack: no steady angle error, and the motor holds
    trail · m · (lr/L) · a_y / ratio of column torque against it (hand-computed)."""
    vehicle = vehicle_params("mkz")
    params = actuator_params("mkz", "eps")
    t, y, loop = step_response(params, "mkz", seconds=4.0, lat_accel=3.0)
    assert y[-1] == pytest.approx(1.0, abs=0.01)
    load = params.trail_m * vehicle.mass_kg * vehicle.lr / vehicle.wheelbase_m * 3.0 / vehicle.steer_ratio
    assert loop.rack_torque == pytest.approx(load)
    assert loop.motor_torque == pytest.approx(load, abs=params.friction_nm + 1e-6)
    assert load > 2.0                                    # N·m: the load is not negligible


def test_torque_and_rate_saturate():
    params = actuator_params("mkz", "eps")
    t, y, loop = step_response(params, "mkz", amplitude=math.radians(300.0), seconds=0.3)
    rate = np.diff(y * math.radians(300.0)) / DT
    assert rate.max() <= params.rate_max_rad_s + 1e-9
    assert rate.max() == pytest.approx(params.rate_max_rad_s, rel=0.02)
    low_torque = dataclasses.replace(params, torque_max_nm=2.0)
    loop = PositionLoop(low_torque, vehicle_params("mkz"), DT)
    torques = []
    for _ in range(50):
        loop.step(math.radians(300.0), 100.0, 0.0, 0.0)
        torques.append(loop.motor_torque)
    assert max(abs(x) for x in torques) == pytest.approx(2.0)


def test_coulomb_friction_holds_the_wheel_against_a_small_torque():
    """Disengaged (no motor torque), a disturbance below the friction level does not move the wheel."""
    params = actuator_params("mkz", "hydraulic")
    loop = PositionLoop(params, vehicle_params("mkz"), DT)
    loop.release()
    for _ in range(100):
        loop.step(None, 100.0, 0.0, 0.9 * params.friction_nm)
    assert loop.angle == 0.0 and loop.motor_torque == 0.0
    for _ in range(10):
        loop.step(None, 100.0, 0.0, 2.0 * params.friction_nm)
    assert loop.angle < 0.0                              # a larger one does (the load pushes it back)


def test_ecu_reports_the_motor_torque_within_the_signal_range():
    """The SteeringReport TORQUE carries what the motor applies, clipped to the DBC's range."""
    params = dataclasses.replace(EcuParams(), actuator="eps", position_loop=actuator_params("mkz", "eps"),
                                 noise_rad=0.0, torque_noise_nm=0.0, tau_s=0.0)
    ecu = SteeringEcu(params, vehicle_params("mkz"), np.random.default_rng(0), DT)
    for k in range(200):
        if k % 5 == 0:
            ecu.on_command(math.radians(20.0), True, k // 5, False, 0.0, k * DT)
        ecu.step((k + 1) * DT, 2.0)
        assert ecu.loop is not None
        assert ecu.torque == pytest.approx(max(-params.torque_max_nm, min(params.torque_max_nm,
                                                                          ecu.loop.motor_torque)))
    assert ecu.angle == pytest.approx(math.radians(20.0), abs=math.radians(1.5))
    assert ecu.torque > 0.5                             # holding the rack load of 2 m/s²


def test_override_and_disengagement_leave_the_motor_without_torque():
    from dbw_gateway.sim.ecu import OverrideEvent

    params = dataclasses.replace(EcuParams(), actuator="eps", position_loop=actuator_params("mkz", "eps"),
                                 noise_rad=0.0, torque_noise_nm=0.0)
    event = OverrideEvent(start_s=1.0, duration_s=0.5, angle_rad=math.radians(20.0))
    ecu = SteeringEcu(params, vehicle_params("mkz"), np.random.default_rng(0), DT, (event,))
    during, after = [], []
    for k in range(300):
        now = k * DT
        if k % 5 == 0:
            ecu.on_command(0.0, True, (k // 5) % 256, False, 0.0, now)
        ecu.step(now + DT, 0.0)
        if 1.05 <= now + DT < 1.5:
            during.append((ecu.override, ecu.enabled, ecu.torque, ecu.angle))
        if now + DT > 2.8:
            after.append((ecu.enabled, ecu.angle))
    assert all(o and not e and t == 0.0 for o, e, t, _ in during)
    assert max(abs(a) for *_, a in during) > math.radians(10.0)     # the driver turned the wheel
    assert all(e for e, _ in after)
    assert abs(after[-1][1]) < math.radians(1.0)                    # re-engaged, back on the command
