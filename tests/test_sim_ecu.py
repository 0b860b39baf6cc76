"""Steering ECU model: delay, lag/rate limit, backlash, engagement rules, override (no bus needed)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dbw_gateway.sim.ecu import OverrideEvent, SteeringEcu
from dbw_gateway.sim.params import EcuParams, VehicleParams

DT = 0.01
QUIET = dict(disturbance_rad=0.0, disturbance_per_lat_accel=0.0, noise_rad=0.0, torque_noise_nm=0.0)


def make_ecu(overrides=(), **changes) -> SteeringEcu:
    params = dataclasses.replace(EcuParams(), **{**QUIET, **changes})
    return SteeringEcu(params, VehicleParams(), np.random.default_rng(0), DT, overrides)


def drive(ecu: SteeringEcu, command, steps: int, start_step: int = 0, count_start: int = 0,
          command_every: int = 5, enable: bool = True, svel: float = 0.0) -> list[float]:
    """Feed `command` (a function of time) every 50 ms with a rolling counter; return the angle per step."""
    angles = []
    count = count_start
    for k in range(start_step, start_step + steps):
        now = k * DT
        if k % command_every == 0:
            ecu.on_command(command(now), enable, count % 256, False, svel, now)
            count += 1
        ecu.step(now + DT, 0.0)
        angles.append(ecu.angle)
    return angles


def test_step_command_reaches_the_wheel_after_the_transport_delay():
    ecu = make_ecu(backlash_rad=0.0)
    target = math.radians(30.0)
    angles = drive(ecu, lambda t: target if t >= 0.5 - 1e-9 else 0.0, steps=150)
    t = (np.arange(len(angles)) + 1) * DT
    first_move = t[np.flatnonzero(np.abs(angles) > 1e-6)[0]]
    assert first_move == pytest.approx(0.5 + 0.2, abs=DT + 1e-9)
    assert angles[-1] == pytest.approx(target, rel=1e-3)


def test_rate_limit_bounds_the_slew_and_svel_overrides_it():
    ecu = make_ecu(backlash_rad=0.0, lag_s=0.001, rate_max_rad_s=math.radians(200.0))
    angles = np.array(drive(ecu, lambda t: math.radians(400.0), steps=200))
    rate = np.diff(angles) / DT
    assert rate.max() == pytest.approx(math.radians(200.0), rel=1e-6)
    slow = make_ecu(backlash_rad=0.0, lag_s=0.001)
    angles = np.array(drive(slow, lambda t: math.radians(400.0), steps=200, svel=math.radians(50.0)))
    assert (np.diff(angles) / DT).max() == pytest.approx(math.radians(50.0), rel=1e-6)


def test_backlash_leaves_a_dead_band_on_reversal():
    play = math.radians(2.0)
    ecu = make_ecu(backlash_rad=play, lag_s=0.001)
    drive(ecu, lambda t: math.radians(10.0), steps=100)
    high = ecu.angle
    assert high == pytest.approx(math.radians(10.0) - play / 2, abs=1e-6)
    # a reversal smaller than the play does not move the wheel at all
    drive(ecu, lambda t: math.radians(10.0) - 0.9 * play, steps=100, start_step=100, count_start=20)
    assert ecu.angle == pytest.approx(high, abs=1e-9)


def test_lag_slows_the_response():
    fast = make_ecu(backlash_rad=0.0, lag_s=0.001)
    slow = make_ecu(backlash_rad=0.0, lag_s=0.1)
    cmd = math.radians(10.0)
    a_fast = drive(fast, lambda t: cmd, steps=30)
    a_slow = drive(slow, lambda t: cmd, steps=30)
    # 0.1 s after the delay the slow ECU is near 1 - 1/e of the way, the fast one is there
    assert a_fast[29] == pytest.approx(cmd, rel=1e-3)
    assert a_slow[29] == pytest.approx(cmd * (1 - math.exp(-1.0)), rel=0.1)


def test_disengages_with_timeout_when_commands_stop_and_recovers():
    ecu = make_ecu()
    drive(ecu, lambda t: 0.1, steps=50)
    assert ecu.enabled and not ecu.timeout
    held = ecu.angle
    # no command from t = 0.5 s on
    engaged = []
    for k in range(50, 80):
        ecu.step((k + 1) * DT, 0.0)
        engaged.append(ecu.enabled)
    t_off = 0.5 + (engaged.index(False) + 1) * DT
    assert t_off == pytest.approx(0.45 + 0.10, abs=2 * DT)  # last command at 0.45 s, 100 ms watchdog
    assert ecu.timeout and not ecu.enabled
    assert ecu.angle == pytest.approx(held, abs=1e-3)        # nobody steers: the wheel stays put
    drive(ecu, lambda t: 0.1, steps=10, start_step=80, count_start=10)
    assert ecu.enabled and not ecu.timeout


def test_stalled_counter_disengages():
    ecu = make_ecu()
    drive(ecu, lambda t: 0.1, steps=50)
    assert ecu.enabled
    for k in range(50, 90):
        if k % 5 == 0:
            ecu.on_command(0.1, True, 7, False, 0.0, k * DT)  # same COUNT every frame
        ecu.step((k + 1) * DT, 0.0)
    assert not ecu.enabled and ecu.timeout


def test_enable_bit_clear_means_no_steering():
    ecu = make_ecu()
    drive(ecu, lambda t: 0.3, steps=100, enable=False)
    assert not ecu.enabled and not ecu.timeout
    assert ecu.angle == pytest.approx(0.0, abs=1e-9)


def test_driver_override_lets_go_and_reports_it():
    event = OverrideEvent(start_s=1.0, duration_s=0.5, angle_rad=math.radians(20.0))
    ecu = make_ecu(overrides=(event,))
    states = []
    for k in range(300):
        now = k * DT
        if k % 5 == 0:
            ecu.on_command(0.0, True, (k // 5) % 256, False, 0.0, now)
        ecu.step(now + DT, 0.0)
        states.append((now + DT, ecu.enabled, ecu.override, ecu.angle))
    during = [s for s in states if 1.05 <= s[0] < 1.5]
    assert all(s[2] and not s[1] for s in during)
    assert max(abs(s[3]) for s in during) > math.radians(10.0)   # the driver turned the wheel
    after = [s for s in states if s[0] >= 1.6]
    assert all(s[1] and not s[2] for s in after)                 # re-engaged once released


def test_torque_estimate_follows_lateral_load():
    ecu = make_ecu()
    drive(ecu, lambda t: 0.0, steps=20)
    ecu.step(0.21, 3.0)
    left = ecu.torque
    ecu.step(0.22, -3.0)
    assert left > 1.0 and ecu.torque < -1.0
    ecu.step(0.23, 100.0)
    assert ecu.torque == pytest.approx(EcuParams().torque_max_nm)


@pytest.mark.parametrize("tau", [0.0, 0.1, 0.2, 0.3])
def test_transport_delay_is_exactly_tau_in_plant_steps(tau):
    """A command received at t0 acts in the step [t0 + τ, t0 + τ + dt]: τ/dt whole steps after the step
    it would act in without delay (the line used to be one step short: 19 × 10 ms for 0.2 s)."""
    ecu = make_ecu(backlash_rad=0.0, lag_s=0.0, tau_s=tau, rate_max_rad_s=1e3)
    assert ecu.delay_steps == round(tau / DT)
    arrival_step = 50
    angles = drive(ecu, lambda t: 0.3 if t >= arrival_step * DT - 1e-9 else 0.0, steps=100)
    # angles[k] is the angle at the end of step k, i.e. at (k + 1)·dt; without delay angles[50] moves
    first = int(np.flatnonzero(np.abs(angles) > 1e-12)[0])
    assert first - arrival_step == round(tau / DT)
    assert angles[first] == pytest.approx(0.3)               # lag 0: the whole step at once
