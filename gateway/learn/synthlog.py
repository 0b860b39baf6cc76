"""A synthetic CAN log with a known delay, for the pipeline's own tests (not a vehicle model).

The simulator (`dbw_gateway.sim`) makes the real training data; this writes a small log whose answer is
known — measured angle = command delayed by exactly `delay_s` plus white noise — so the tests of
record/dataset/analyze/train can check their results against it without running the simulator.
Frames are encoded with cantools from the project's DBC and written with python-can's `Logger`.
"""

from __future__ import annotations

from pathlib import Path

import can
import cantools
import numpy as np

from .carconfig import DEFAULT_LOG_CHANNELS

COMMAND_PERIOD_S = 0.05
REPORT_PERIOD_S = 0.02
VEHICLE, PLANNER = DEFAULT_LOG_CHANNELS["vehicle"], DEFAULT_LOG_CHANNELS["planner"]


def smooth_signal(t: np.ndarray, rng: np.random.Generator, amplitude: float, n_sines: int = 5) -> np.ndarray:
    out = np.zeros_like(t)
    for _ in range(n_sines):
        out += amplitude / n_sines * np.sin(2 * np.pi * rng.uniform(0.03, 0.5) * t + rng.uniform(0, 2 * np.pi))
    return out


def _sized(data: bytes, length: int | None) -> bytes:
    if length is None:
        return data
    return data[:length] if len(data) >= length else data + bytes(length - len(data))


def write_synthetic_log(path: str | Path, dbc_path: str | Path, duration_s: float = 60.0,
                        delay_s: float = 0.2, noise_rad: float = 0.01, seed: int = 0,
                        drop_every: int = 0, imu_length: int | None = None) -> None:
    """Planner commands on channels 1 (planner) and 0 (vehicle, pass-through), reports on channel 0.

    `imu_length` pads (or cuts) AccelReport and GyroReport frames to that many bytes (the kit sends 6
    and 4 as the DBC declares; earlier set-ups sent 8; a cut frame exercises the length check).

    `drop_every` > 0 leaves out every n-th planner command (a COUNT gap) to exercise drop detection.
    """
    db = cantools.database.load_file(str(dbc_path))
    assert isinstance(db, cantools.database.can.Database), f"{dbc_path} is not a CAN database"
    rng = np.random.default_rng(seed)
    cmd_msg = db.get_message_by_name("SteeringCmd")
    rep_msg = db.get_message_by_name("SteeringReport")
    whl_msg = db.get_message_by_name("WheelSpeedReport")
    acc_msg = db.get_message_by_name("AccelReport")
    gyr_msg = db.get_message_by_name("GyroReport")
    t_fine = np.arange(0.0, duration_s + 1.0, 0.01)
    command_deg = np.degrees(smooth_signal(t_fine, rng, 1.2))
    speed_ms = 8.0 + 2.0 * np.sin(2 * np.pi * 0.02 * t_fine)

    def command_at(t: float) -> float:
        return float(np.interp(t, t_fine, command_deg))

    frames: list[can.Message] = []
    for k, t in enumerate(np.arange(0.0, duration_s, COMMAND_PERIOD_S)):
        if drop_every and k % drop_every == drop_every - 1:
            continue
        data = cmd_msg.encode({"SCMD": round(command_at(t), 1), "EN": 1, "CLEAR": 0, "IGNORE": 0, "QUIET": 0,
                               "CMD_TYPE": 0, "SVEL": 0, "COUNT": k % 256})
        for channel in (PLANNER, VEHICLE):
            frames.append(can.Message(timestamp=t + (1e-4 if channel == VEHICLE else 0.0), arbitration_id=cmd_msg.frame_id,
                                      is_extended_id=False, data=data, channel=channel))
    for t in np.arange(0.0, duration_s, REPORT_PERIOD_S):
        angle = command_at(t - delay_s) + np.degrees(rng.normal(0.0, noise_rad))
        angle = float(np.clip(angle, -499.0, 499.0))
        speed = float(np.interp(t, t_fine, speed_ms))
        yaw = speed * np.tan(np.radians(angle) / 14.8) / 2.85
        rep = rep_msg.encode({"ANGLE": round(angle, 1), "CMD": round(command_at(t), 1), "TMODE": 0,
                              "SPEED": round(speed * 3.6, 2), "TORQUE": float(np.clip(0.02 * angle, -8, 7.9)),
                              "ENABLED": 1, "OVERRIDE": 0, "FLTPWR": 0, "FLTWDC": 0, "FLTBUS1": 0,
                              "FLTBUS2": 0, "FLTCAL": 0, "TMOUT": 0})
        wheel = speed / 0.35
        whl = whl_msg.encode({"FL": wheel * (1 - 0.1 * yaw), "FR": wheel * (1 + 0.1 * yaw),
                              "RL": wheel * (1 - 0.09 * yaw), "RR": wheel * (1 + 0.09 * yaw)})
        acc = _sized(acc_msg.encode({"ACCEL_LAT": float(np.clip(speed * yaw, -300, 300)),
                                     "ACCEL_LONG": 0.1 * np.cos(t), "ACCEL_VERT": 9.81 + rng.normal(0, 0.05)}),
                     imu_length)
        for offset, message, data in ((1e-3, rep_msg, rep), (2e-3, whl_msg, whl), (3e-3, acc_msg, acc)):
            frames.append(can.Message(timestamp=t + offset, arbitration_id=message.frame_id,
                                      is_extended_id=False, data=data, channel=VEHICLE))
    for t in np.arange(0.0, duration_s, 0.01):
        angle = command_at(t - delay_s)
        speed = float(np.interp(t, t_fine, speed_ms))
        yaw = float(np.clip(speed * np.tan(np.radians(angle) / 14.8) / 2.85, -6.5, 6.5))
        gyr = _sized(gyr_msg.encode({"GYRO_ROLL": 0.01 * yaw, "GYRO_YAW": yaw}), imu_length)
        frames.append(can.Message(timestamp=t + 4e-3, arbitration_id=gyr_msg.frame_id,
                                  is_extended_id=False, data=gyr, channel=VEHICLE))
    frames.sort(key=lambda m: m.timestamp)
    with can.Logger(str(path)) as logger:
        for frame in frames:
            logger.on_message_received(frame)
