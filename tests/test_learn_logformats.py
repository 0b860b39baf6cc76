"""Logs from other tools and the kit's real frame lengths reach `dataset` (and `calibrate`) intact.

The same synthetic drive is written by python-can's writers (.blf, Vector .asc, candump -L .log) with
the kit's 6-byte AccelReport / 4-byte GyroReport frames and with 8-byte ones; every variant must decode
to the same role values. A hand-written candump -L file (the text the tool prints) is read too, and a
GyroReport cut to 3 bytes is refused with a message naming its length.
"""

from __future__ import annotations

import numpy as np
import pytest

from dbw_gateway.errors import UserError
from dbw_gateway.learn.canlog import decode_log
from dbw_gateway.learn.carconfig import load_learn_config
from dbw_gateway.learn.synthlog import write_synthetic_log

from .conftest import DBC_PATH, DEFAULT_CONFIG

ROLES = ["command_in", "measured_angle", "yaw_rate", "accel_lat", "speed"]


@pytest.fixture(scope="module")
def config():
    return load_learn_config(DEFAULT_CONFIG)


@pytest.fixture(scope="module")
def reference(tmp_path_factory, config):
    path = tmp_path_factory.mktemp("ref") / "kit.blf"
    write_synthetic_log(path, DBC_PATH, duration_s=5.0, seed=4)
    return decode_log(path, config, roles=ROLES)


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
@pytest.mark.parametrize("imu_length", [None, 8])
def test_every_format_and_imu_length_decodes_the_same(tmp_path, config, reference, suffix, imu_length):
    path = tmp_path / f"drive{suffix}"
    write_synthetic_log(path, DBC_PATH, duration_s=5.0, seed=4, imu_length=imu_length)
    log = decode_log(path, config, roles=ROLES)
    assert log.decode_errors == 0 and log.channels_seen == [0, 1]
    for role in ROLES:
        np.testing.assert_allclose(log.series[role].value, reference.series[role].value, atol=1e-9)
        np.testing.assert_allclose(log.series[role].t, reference.series[role].t, atol=2e-6)   # .asc: µs


def test_the_kit_frames_are_six_and_four_bytes(tmp_path):
    import can

    path = tmp_path / "kit.log"
    write_synthetic_log(path, DBC_PATH, duration_s=1.0, seed=1)
    lengths = {}
    with can.LogReader(str(path)) as reader:
        for message in reader:
            lengths[message.arbitration_id] = len(message.data)
    assert lengths[0x06B] == 6 and lengths[0x06C] == 4 and lengths[0x065] == 8


def test_hand_written_candump_text_is_read(tmp_path, config):
    # what `candump -L can0 can1` prints (the planner on can1, the car on can0)
    lines = []
    for k in range(40):
        t = 1700000000.0 + 0.02 * k
        lines += [f"({t:.6f}) can1 064#{k % 10:02X}00010000000000",            # SCMD 0.1·k deg, EN
                  f"({t + 0.001:.6f}) can0 065#0A000000E8030000",              # ANGLE 1.0 deg, SPEED 10 km/h
                  f"({t + 0.002:.6f}) can0 06C#00001027",                      # GYRO_YAW 10000 · 0.0002
                  f"({t + 0.003:.6f}) can0 06B#6400000000000000"]              # ACCEL_LAT 1.00, 8 bytes
    path = tmp_path / "candump-2026-12-14.log"
    path.write_text("\n".join(lines) + "\n")
    log = decode_log(path, config, roles=["command_in", "measured_angle", "speed", "yaw_rate", "accel_lat"])
    assert log.channels_seen == [0, 1] and log.decode_errors == 0
    assert log.series["yaw_rate"].value[0] == pytest.approx(2.0)
    assert log.series["accel_lat"].value[0] == pytest.approx(1.0)
    assert log.series["speed"].value[0] == pytest.approx(10 / 3.6)
    assert log.series["measured_angle"].value[0] == pytest.approx(np.radians(1.0))
    assert log.series["command_in"].value[3] == pytest.approx(np.radians(0.3))


def test_a_frame_missing_signal_bytes_is_named_with_its_length(tmp_path, config):
    path = tmp_path / "cut.blf"
    write_synthetic_log(path, DBC_PATH, duration_s=2.0, seed=2, imu_length=3)
    with pytest.raises(UserError, match=r"yaw_rate \(GyroReport\.GYRO_YAW, channel 0: its frames have 3 bytes, "
                                        r"its signals use 4\)"):
        decode_log(path, config, roles=["command_in", "measured_angle", "yaw_rate"])
    log = decode_log(path, config, roles=["command_in", "measured_angle", "yaw_rate"], optional=["yaw_rate"])
    assert "yaw_rate" not in log.series and log.decode_errors > 0
    assert any("left out: yaw_rate" in note for note in log.notes)
