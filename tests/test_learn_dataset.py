"""`dbw-gateway dataset`: logs in each python-can format → the aligned SI table; bad logs → one line, exit 2."""

from __future__ import annotations

import math
import subprocess
import sys

import can
import cantools
import numpy as np
import pytest

from dbw_gateway.learn.canlog import decode_log
from dbw_gateway.learn.carconfig import DEFAULT_LOG_CHANNELS, load_learn_config
from dbw_gateway.learn.synthlog import write_synthetic_log
from dbw_gateway.learn.table import CANDIDATE_FEATURES, AlignedTable, build_table

from .conftest import DBC_PATH, DEFAULT_CONFIG, REPO


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dbw_gateway.cli", *args], capture_output=True, text=True,
                          cwd=REPO, timeout=120)


def test_channel_convention_is_the_simulators():
    from dbw_gateway.sim.logs import PLANNER_CHANNEL, VEHICLE_CHANNEL

    assert DEFAULT_LOG_CHANNELS == {"vehicle": VEHICLE_CHANNEL, "planner": PLANNER_CHANNEL}


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
def test_every_format_gives_the_same_table(tmp_path, suffix):
    log = tmp_path / f"drive{suffix}"
    write_synthetic_log(log, DBC_PATH, duration_s=8.0, seed=4)
    table = build_table([decode_log(log, load_learn_config(DEFAULT_CONFIG))], period_s=0.05)
    reference = tmp_path / "ref.blf"
    write_synthetic_log(reference, DBC_PATH, duration_s=8.0, seed=4)
    expected = build_table([decode_log(reference, load_learn_config(DEFAULT_CONFIG))], period_s=0.05)
    valid = table["valid"]
    assert valid.sum() >= 150
    for name in ("command_in", "measured_angle", "speed", "yaw_rate", "wheel_speed_rr"):
        np.testing.assert_allclose(table[name][valid], expected[name][valid], atol=1e-6)


def test_table_is_si_latest_value_and_has_table_i_features(tmp_path):
    log = tmp_path / "drive.blf"
    write_synthetic_log(log, DBC_PATH, duration_s=10.0, seed=1)
    table = build_table([decode_log(log, load_learn_config(DEFAULT_CONFIG))], period_s=0.05)
    assert set(CANDIDATE_FEATURES) <= set(table.columns)
    valid = table["valid"]
    # synthetic speed is 8 ± 2 m/s, sent in km/h with 0.01 resolution
    assert table["speed"][valid].min() > 5.9 and table["speed"][valid].max() < 10.1
    # angles in rad: the synthetic command stays within ±1.2 rad of steering-wheel angle
    assert np.abs(table["command_in"][valid]).max() < 1.25
    np.testing.assert_allclose(table["error_in"], table["command_in"] - table["measured_angle"])
    # latest-value sampling: row k holds the command frame sent at t_0 + k·T (frames every 0.05 s)
    frames = [m for m in can.LogReader(str(log)) if m.arbitration_id == 0x64 and m.channel == 1]
    db = cantools.database.load_file(str(DBC_PATH))
    scmd_deg = db.decode_message(0x64, bytes(frames[7].data))["SCMD"]
    assert table["command_in"][7] == pytest.approx(math.radians(scmd_deg), abs=1e-9)
    assert table["t"][1] - table["t"][0] == pytest.approx(0.05)


def test_cli_writes_npz_and_csv(tmp_path):
    log = tmp_path / "drive.log"
    write_synthetic_log(log, DBC_PATH, duration_s=5.0)
    out = tmp_path / "d.npz"
    result = _cli("dataset", str(log), "-c", str(DEFAULT_CONFIG), "-o", str(out), "--csv", str(tmp_path / "d.csv"))
    assert result.returncode == 0, result.stderr
    table = AlignedTable.load_npz(out)
    assert table.period_s == 0.05 and table.n_rows == 100
    header = (tmp_path / "d.csv").read_text().splitlines()[0].split(",")
    assert "measured_angle" in header and "turning_radius_inv" in header


def _assert_one_line_error(result: subprocess.CompletedProcess, *needles: str) -> None:
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "Traceback" not in result.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


def test_missing_log_file(tmp_path):
    result = _cli("dataset", str(tmp_path / "nope.blf"), "-c", str(DEFAULT_CONFIG), "-o", str(tmp_path / "x.npz"))
    _assert_one_line_error(result, "nope.blf", "not found")


def test_empty_log(tmp_path):
    empty = tmp_path / "empty.log"
    empty.write_text("")
    result = _cli("dataset", str(empty), "-c", str(DEFAULT_CONFIG), "-o", str(tmp_path / "x.npz"))
    _assert_one_line_error(result, "empty.log", "no CAN data frames")


def test_corrupt_blf(tmp_path):
    good = tmp_path / "good.blf"
    write_synthetic_log(good, DBC_PATH, duration_s=2.0)
    bad = tmp_path / "bad.blf"
    bad.write_bytes(b"LOGG" + bytes(range(256)) * 8)
    result = _cli("dataset", str(bad), "-c", str(DEFAULT_CONFIG), "-o", str(tmp_path / "x.npz"))
    _assert_one_line_error(result, "bad.blf")


def test_garbage_candump_log(tmp_path):
    bad = tmp_path / "bad.log"
    bad.write_text("(0.000000) can0 064#0102\nthis is not a candump line\n")
    result = _cli("dataset", str(bad), "-c", str(DEFAULT_CONFIG), "-o", str(tmp_path / "x.npz"))
    _assert_one_line_error(result, "bad.log")


def test_missing_signal_names_role_and_message(tmp_path):
    log = tmp_path / "drive.blf"
    write_synthetic_log(log, DBC_PATH, duration_s=3.0)
    stripped = tmp_path / "no_wheels.blf"
    with can.Logger(str(stripped)) as writer:
        for message in can.LogReader(str(log)):
            if message.arbitration_id != 0x6A:
                writer.on_message_received(message)
    result = _cli("dataset", str(stripped), "-c", str(DEFAULT_CONFIG), "-o", str(tmp_path / "x.npz"))
    _assert_one_line_error(result, "no_wheels.blf", "wheel_speed_fl", "WheelSpeedReport")
    # restricting the roles makes the same log usable
    ok = _cli("dataset", str(stripped), "-c", str(DEFAULT_CONFIG), "-o", str(tmp_path / "x.npz"),
              "--roles", "command_in,measured_angle,speed")
    assert ok.returncode == 0, ok.stderr


def test_not_a_dataset(tmp_path):
    bogus = tmp_path / "bogus.npz"
    bogus.write_bytes(b"not a zip")
    result = _cli("analyze", "delay", str(bogus), "-o", str(tmp_path / "d"))
    _assert_one_line_error(result, "bogus.npz", "not a dbw-gateway dataset")


@pytest.mark.parametrize("extra, needle", [
    (["--features", "command_in,steering_feel"], "steering_feel"),
    (["--features", "command_in,error_in"], "error_in"),
    (["--tau", "soon"], "--tau"),
    (["--networks", "tdnn,gru"], "gru"),
])
def test_train_rejects_bad_arguments_in_one_line(tmp_path, extra, needle):
    log = tmp_path / "drive.blf"
    write_synthetic_log(log, DBC_PATH, duration_s=20.0)
    table = build_table([decode_log(log, load_learn_config(DEFAULT_CONFIG))], period_s=0.05)
    dataset = tmp_path / "d.npz"
    table.save_npz(dataset)
    result = _cli("train", str(dataset), "-o", str(tmp_path / "t"), "--starts", "1", "--max-iter", "5",
                  "--table2-sizes", "", "--no-progress", *extra)
    _assert_one_line_error(result, needle)
