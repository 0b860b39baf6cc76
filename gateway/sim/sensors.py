"""The car's reports: steering (50 Hz), wheel speeds and accelerations (50 Hz), gyro (100 Hz).

Values come from the vehicle model and the ECU in SI; IMU noise is added here, steering-angle noise in
the ECU; the DBC's scaling does the quantisation (0.1° angle, 0.01 km/h speed, 0.0625 N·m torque…).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import can
import numpy as np

from .ecu import SteeringEcu
from .frames import SimCodec
from .params import G, SensorParams
from .vehicle import VehicleOutputs

MAX_LISTED_CYCLE = 10_000   # steps of a report cycle listed at most (100 s at 10 ms)


class ReportSchedule:
    """Which reports are due at a simulation step; periods are whole multiples of the step."""

    def __init__(self, params: SensorParams, dt: float) -> None:
        def every(period: float) -> int:
            steps = int(round(period / dt))
            if steps < 1 or abs(steps * dt - period) > 1e-9:
                raise ValueError(f"report period {period} s is not a multiple of the step {dt} s")
            return steps

        self.periods = {"SteeringReport": every(params.steering_period_s),
                        "WheelSpeedReport": every(params.wheel_period_s),
                        "AccelReport": every(params.accel_period_s),
                        "GyroReport": every(params.gyro_period_s)}
        # the pattern repeats every lcm of the periods (in steps): listed once, looked up per step
        # (periods whose lcm is long, primes of many steps, are worked out step by step instead)
        cycle = math.lcm(*self.periods.values())
        self._due = tuple(self._due_at(step) for step in range(cycle)) if cycle <= MAX_LISTED_CYCLE else ()

    def _due_at(self, step: int) -> tuple[str, ...]:
        return tuple(name for name, every in self.periods.items() if step % every == 0)

    def due(self, step: int) -> tuple[str, ...]:
        due = self._due
        return due[step % len(due)] if due else self._due_at(step)


class SensorSuite:
    """Builds the report frames from the plant state."""

    def __init__(self, params: SensorParams, codec: SimCodec, rng: np.random.Generator) -> None:
        self.params = params
        self.codec = codec
        self.rng = rng

    def frames(self, names: Sequence[str], now: float, vehicle: VehicleOutputs, ecu: SteeringEcu,
               grade: float) -> list[can.Message]:
        out = []
        reports = self.codec.reports
        normal = self.rng.standard_normal
        p = self.params
        for name in names:
            if name == "SteeringReport":
                values = {"ANGLE": ecu.measured, "CMD": ecu.command, "SPEED": vehicle.speed,
                          "TORQUE": ecu.torque, "ENABLED": float(ecu.enabled),
                          "OVERRIDE": float(ecu.override), "TMOUT": float(ecu.timeout)}
            elif name == "WheelSpeedReport":
                fl, fr, rl, rr = vehicle.wheel_speeds
                values = {"FL": fl, "FR": fr, "RL": rl, "RR": rr}
            elif name == "AccelReport":
                values = {"ACCEL_LAT": vehicle.lat_accel + p.accel_noise_m_s2 * normal(),
                          "ACCEL_LONG": vehicle.long_accel + G * math.sin(math.atan(grade))
                          + p.accel_noise_m_s2 * normal(),
                          "ACCEL_VERT": G * math.cos(math.atan(grade)) + p.accel_noise_m_s2 * normal()}
            else:
                values = {"GYRO_ROLL": vehicle.roll_rate + p.gyro_noise_rad_s * normal(),
                          "GYRO_YAW": vehicle.yaw_rate + p.gyro_noise_rad_s * normal()}
            out.append(reports[name].frame(values, now))
        return out
