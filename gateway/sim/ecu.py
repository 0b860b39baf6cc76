"""Steering ECU model: what a Dataspeed-style angle-controlled EPS does with the command it receives.

Signal path (all steering-wheel angles, rad), actuator "delay" (the default):
    command u → transport delay τ → first-order lag → rate limit → backlash → + disturbance = true angle
    true angle + sensor noise → report (the DBC quantises it to 0.1°)
Actuators "eps" and "hydraulic" replace lag/rate/backlash by a position loop on a motor
(`dbw_gateway.sim.actuators.PositionLoop`) after the same transport delay; the disturbance is then a
torque on the column and the reported torque is the motor torque the loop applies.

A command received at t is the motor's target from t + τ on: it acts in the plant step that starts at
t + τ, so with τ = 0.2 s and dt = 10 ms the target moves the wheel in the 21st step after its arrival
(the first step acts over [t, t + dt] when τ = 0).

Engagement follows the Dataspeed rules: the ECU steers only while EN = 1, commands are fresh (one
within `timeout_s`) and the rolling counter moves; a timeout or stalled counter disengages it with
TMOUT = 1; a driver override (injected by the scenario) disengages it with OVERRIDE = 1. It re-engages
on the next fresh, counting command with EN = 1 once the cause has gone. Disengaged, the motor holds
no target: the angle stays where it was (or follows the driver during an override).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .actuators import PositionLoop
from .params import EcuParams, VehicleParams

ACTUATOR_KINDS = ("delay", "eps", "hydraulic")


@dataclass(frozen=True)
class OverrideEvent:
    """The driver grabs the wheel at `start_s` for `duration_s` and turns it by `angle_rad` (relative)."""

    start_s: float
    duration_s: float
    angle_rad: float = 0.0

    def active(self, now: float) -> bool:
        return self.start_s <= now < self.start_s + self.duration_s


class SteeringEcu:
    """Pure step model; the runner feeds it decoded commands and reads its state for the reports."""

    DRIVER_LAG_S = 0.3  # how quickly the driver's hands move the wheel during an override

    def __init__(self, params: EcuParams, vehicle: VehicleParams, rng: np.random.Generator,
                 dt: float, overrides: tuple[OverrideEvent, ...] = ()) -> None:
        self.params = params
        self.vehicle = vehicle
        self.rng = rng
        self.dt = dt
        self.overrides = overrides
        if params.actuator not in ACTUATOR_KINDS:
            raise ValueError(f"actuator {params.actuator!r} unknown (known: {', '.join(ACTUATOR_KINDS)})")
        # a target received before the step [t, t + dt] acts in the step [t + τ, t + τ + dt]: the line
        # holds τ/dt older targets plus the one just written (τ = 0: the line is that one entry)
        self.delay_steps = max(0, int(round(params.tau_s / dt)))
        self._delay_line = [0.0] * (self.delay_steps + 1)
        self._delay_index = 0
        self._lag_alpha = 1.0 - math.exp(-dt / params.lag_s) if params.lag_s > 0 else 1.0
        self._ou_a = math.exp(-dt / params.disturbance_tc_s)
        self._ou_b = math.sqrt(1.0 - self._ou_a ** 2)
        # command state (what arrived on the bus)
        self.command = 0.0
        self.enable_requested = False
        self.rate_limit = params.rate_max_rad_s
        self.last_command_time = -math.inf
        self.last_count: int | None = None
        self.stalled_frames = 0
        # engagement state
        self.enabled = False
        self.timeout = False
        self.override = False
        self._override_target = 0.0
        # actuator state
        self.motor = 0.0          # after lag and rate limit
        self.column = 0.0         # after backlash
        self.disturbance_unit = 0.0
        self.angle = 0.0          # true steering-wheel angle
        self.angle_rate = 0.0
        self.measured = 0.0
        self.torque = 0.0
        self.applied_target = 0.0  # delayed target the motor chased this step (ground truth)
        self.loop = None if params.actuator == "delay" else PositionLoop(params.position_loop, vehicle, dt)

    # -- bus side ---------------------------------------------------------------------------------
    def on_command(self, angle: float, enable: bool, count: int, clear: bool, svel: float, now: float) -> None:
        """A steering command frame arrived (values decoded, SI). `svel` 0 means the ECU default rate."""
        del clear  # override is not latched in this model; CLEAR is accepted and has nothing to clear
        if self.last_count is not None and count == self.last_count:
            self.stalled_frames += 1
        else:
            self.stalled_frames = 0
        self.last_count = count
        self.command = max(-self.vehicle.sw_angle_max_rad, min(self.vehicle.sw_angle_max_rad, angle))
        self.enable_requested = bool(enable)
        self.rate_limit = svel if svel > 0 else self.params.rate_max_rad_s
        if self.stalled_frames < self.params.counter_stall_frames:
            self.last_command_time = now

    # -- time side --------------------------------------------------------------------------------
    def step(self, now: float, lat_accel: float) -> None:
        """Advance one period `dt` ending at `now`."""
        p = self.params
        fresh = (now - self.last_command_time) <= p.timeout_s + 1e-9
        driver = next((ev for ev in self.overrides if ev.active(now)), None) if self.overrides else None
        if driver is not None and not self.override:
            self._override_target = self.angle + driver.angle_rad
        self.override = driver is not None
        if self.override:
            self.enabled = False
        elif self.enabled and not fresh:
            self.enabled = False
            self.timeout = True
        elif fresh and self.enable_requested:
            self.enabled = True
            self.timeout = False
        elif not self.enable_requested:
            self.enabled = False

        # transport delay line of the target the motor controller receives
        self._delay_index = (self._delay_index + 1) % len(self._delay_line)
        self._delay_line[self._delay_index] = self.command if self.enabled else self.motor
        delayed = self._delay_line[(self._delay_index + 1) % len(self._delay_line)]
        previous_angle = self.angle
        if self.loop is not None:
            self._step_position_loop(delayed, lat_accel, previous_angle)
            return
        if self.override:
            self.motor += (1.0 - math.exp(-self.dt / self.DRIVER_LAG_S)) * (self._override_target - self.motor)
            self.column = self.motor
        else:
            if not self.enabled:
                delayed = self.motor  # nobody asks for an angle: the wheel stays put
            self.applied_target = delayed
            step = self._lag_alpha * (delayed - self.motor)
            max_step = self.rate_limit * self.dt
            self.motor += max(-max_step, min(max_step, step))
            half_play = 0.5 * p.backlash_rad
            if self.motor - self.column > half_play:
                self.column = self.motor - half_play
            elif self.motor - self.column < -half_play:
                self.column = self.motor + half_play
        normal = self.rng.standard_normal
        self.disturbance_unit = self._ou_a * self.disturbance_unit + self._ou_b * normal()
        sigma = p.disturbance_rad + p.disturbance_per_lat_accel * abs(lat_accel)
        limit = self.vehicle.sw_angle_max_rad
        self.angle = max(-limit, min(limit, self.column + sigma * self.disturbance_unit))
        self.angle_rate = (self.angle - previous_angle) / self.dt
        self.measured = self.angle + p.noise_rad * normal()
        torque = p.torque_per_lat_accel * lat_accel + p.torque_damping * self.angle_rate
        torque += p.torque_noise_nm * normal()
        self.torque = max(-p.torque_max_nm, min(p.torque_max_nm, torque))

    def _step_position_loop(self, delayed: float, lat_accel: float, previous_angle: float) -> None:
        """EPS / hydraulic: the loop chases the delayed target; disturbance is a column torque."""
        p = self.params
        loop = self.loop
        assert loop is not None
        normal = self.rng.standard_normal
        self.disturbance_unit = self._ou_a * self.disturbance_unit + self._ou_b * normal()
        lp = p.position_loop
        sigma = lp.disturbance_nm + lp.disturbance_per_lat_accel_nm * abs(lat_accel)
        disturbance_torque = sigma * self.disturbance_unit
        if self.override:
            # the driver's hands move the wheel; the motor applies nothing
            target = self._override_target
            self.motor += (1.0 - math.exp(-self.dt / self.DRIVER_LAG_S)) * (target - self.motor)
            loop.hold(self.motor)
        else:
            if not self.enabled:
                loop.release()
            else:
                self.applied_target = delayed
            loop.step(delayed if self.enabled else None, self.rate_limit, lat_accel, disturbance_torque)
            self.motor = loop.angle
        self.column = self.motor
        self.angle = self.motor
        self.angle_rate = (self.angle - previous_angle) / self.dt
        self.measured = self.angle + p.noise_rad * normal()
        torque = loop.motor_torque + p.torque_noise_nm * normal()
        self.torque = max(-p.torque_max_nm, min(p.torque_max_nm, torque))

    @property
    def road_angle(self) -> float:
        """Front-wheel angle the vehicle model receives, rad."""
        return self.angle / self.vehicle.steer_ratio
