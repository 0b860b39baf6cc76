"""Every format python-can writes goes `sim --log` → `dataset` and back to the same table.

One short simulated drive is logged as .blf, .asc, candump .log, .trc, .csv and .mf4 (python-can's
writers, asammdf for MF4) with a fixed wall-clock start; each is decoded through the DBC and the
config's role map and must give the BLF's values at the BLF's (wall-clock) times. Around it: candump
interfaces named planner/vehicle, cut logs, the no-overwrite rule and `record` seeing nothing.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time

import can
import numpy as np
import pytest

from dbw_gateway.cli import main
from dbw_gateway.errors import UserError
from dbw_gateway.learn.canlog import decode_log
from dbw_gateway.learn.carconfig import load_learn_config
from dbw_gateway.sim.plant import SimSettings
from dbw_gateway.sim.runner import run_lockstep
from dbw_gateway.sim.scenarios import get_scenario

from .conftest import DEFAULT_CONFIG

FORMATS = (".blf", ".asc", ".log", ".trc", ".csv", ".mf4")
LOG_START_S = 1_797_321_600.123        # 2026-12-15 08:00:00.123 UTC
ROLES = ["command_in", "command_out", "measured_angle", "speed", "yaw_rate", "accel_lat"]


@pytest.fixture(scope="module")
def config():
    return load_learn_config(DEFAULT_CONFIG)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """The same 3 s drive (one seed) written in every format."""
    out = tmp_path_factory.mktemp("formats")
    paths = {}
    for suffix in FORMATS:
        paths[suffix] = out / f"drive{suffix}"
        run_lockstep(get_scenario("dlc"), SimSettings(seed=2, max_duration_s=3.0), log_path=paths[suffix],
                     log_start_s=LOG_START_S)
    return paths


@pytest.mark.parametrize("suffix", FORMATS)
def test_every_python_can_format_round_trips_through_the_sim_log(logs, config, suffix):
    reference = decode_log(logs[".blf"], config, roles=ROLES)
    log = decode_log(logs[suffix], config, roles=ROLES)
    assert log.decode_errors == 0
    if suffix == ".csv":     # python-can's CSV stores no channel: one channel, the command frame once
        assert log.channels_seen == [0] and "command_out" not in log.series
    else:
        assert log.channels_seen == [0, 1]
    for role in log.series:
        np.testing.assert_allclose(log.series[role].value, reference.series[role].value, atol=1e-9)
        np.testing.assert_allclose(log.series[role].t, reference.series[role].t, atol=2e-6)
    # wall-clock stamps: the log start plus the simulated time
    assert reference.series["command_in"].t[0] == pytest.approx(LOG_START_S, abs=1e-6)
    assert reference.series["measured_angle"].t[-1] - LOG_START_S == pytest.approx(3.0, abs=0.05)


def test_dataset_cli_reads_every_format_to_the_same_table(logs, tmp_path, capsys):
    tables = {}
    for suffix in FORMATS:
        output = tmp_path / f"{suffix[1:]}.npz"
        assert main(["dataset", str(logs[suffix]), "-c", str(DEFAULT_CONFIG), "-o", str(output)]) == 0
        tables[suffix] = np.load(output)
    capsys.readouterr()
    reference = tables[".blf"]
    for suffix, table in tables.items():
        for column in ("t", "command_in", "measured_angle", "speed", "valid"):
            np.testing.assert_allclose(table[column], reference[column], atol=2e-6, err_msg=f"{suffix} {column}")


def test_sim_cli_logs_start_at_the_wall_clock_by_default(tmp_path, config, capsys):
    path = tmp_path / "now.log"
    before = time.time()
    assert main(["sim", "--duration", "0.5", "--log", str(path)]) == 0
    capsys.readouterr()
    first = decode_log(path, config, roles=["command_in", "measured_angle"]).series["command_in"].t[0]
    assert before - 0.01 <= first <= time.time()


def test_candump_interfaces_named_planner_and_vehicle_stay_apart(logs, tmp_path, config, capsys):
    text = logs[".log"].read_text()
    named = tmp_path / "named.log"
    named.write_text(text.replace(" can1 ", " planner ").replace(" can0 ", " vehicle "))
    reference = decode_log(logs[".log"], config, roles=ROLES)
    log = decode_log(named, config, roles=ROLES)          # mapped by name without options
    assert log.channels_seen == ["planner", "vehicle"]
    for role in ROLES:
        np.testing.assert_allclose(log.series[role].value, reference.series[role].value)
    other = tmp_path / "other.log"
    other.write_text(text.replace(" can1 ", " bus-a ").replace(" can0 ", " bus-b "))
    with pytest.raises(UserError, match=r"channels present: bus-a, bus-b.*--planner-channel"):
        decode_log(other, config, roles=ROLES)
    output = tmp_path / "other.npz"
    assert main(["dataset", str(other), "-c", str(DEFAULT_CONFIG), "-o", str(output),
                 "--planner-channel", "bus-a", "--vehicle-channel", "bus-b"]) == 0
    assert main(["dataset", str(logs[".log"]), "-c", str(DEFAULT_CONFIG), "-o", str(tmp_path / "ref.npz")]) == 0
    capsys.readouterr()
    for column in ("command_in", "command_out", "measured_angle", "valid"):
        np.testing.assert_array_equal(np.load(output)[column], np.load(tmp_path / "ref.npz")[column])


@pytest.mark.parametrize("suffix", FORMATS)
def test_a_cut_log_is_one_line_saying_how_much_was_read(logs, tmp_path, config, suffix):
    data = logs[suffix].read_bytes()
    cut = tmp_path / f"cut{suffix}"
    cut.write_bytes(data[: int(len(data) * 0.6) + 3])
    with pytest.raises(UserError) as info:
        decode_log(cut, config, roles=["command_in", "measured_angle"])
    message = str(info.value)
    assert "\n" not in message and str(cut) in message
    assert "truncated" in message and "read " in message and " frames" in message


def test_a_cut_blf_can_be_used_on_request(logs, tmp_path, config, capsys):
    data = logs[".blf"].read_bytes()
    cut = tmp_path / "cut.blf"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    log = decode_log(cut, config, roles=["command_in", "measured_angle"], accept_truncated=True)
    full = decode_log(logs[".blf"], config, roles=["command_in", "measured_angle"])
    n = len(log.series["measured_angle"].t)
    assert 0 < n < len(full.series["measured_angle"].t)
    assert any("cut short" in note for note in log.notes)
    assert main(["dataset", str(cut), "-c", str(DEFAULT_CONFIG), "-o", str(tmp_path / "c.npz")]) == 2
    assert "truncated or corrupt log: read" in capsys.readouterr().err


def test_sim_log_and_record_never_overwrite_silently(tmp_path, capsys):
    log = tmp_path / "old.blf"
    log.write_bytes(b"keep me")
    assert main(["sim", "--duration", "0.2", "--log", str(log)]) == 2
    err = capsys.readouterr().err
    assert "--log" in err and "file exists" in err and "--overwrite" in err and len(err.splitlines()) == 1
    assert log.read_bytes() == b"keep me"
    assert main(["sim", "--duration", "0.2", "--log", str(log), "--overwrite"]) == 0
    assert len(list(can.LogReader(str(log)))) > 10
    capsys.readouterr()
    assert main(["record", "-c", str(DEFAULT_CONFIG), "-o", str(log), "--duration", "0.1"]) == 2
    assert "file exists" in capsys.readouterr().err


def test_record_that_sees_no_frame_warns_and_fails(tmp_path, capsys):
    """The repository's config is on virtual buses nobody else is on: nothing arrives."""
    output = tmp_path / "empty.blf"
    assert main(["record", "-c", str(DEFAULT_CONFIG), "-o", str(output), "--duration", "0.3"]) == 1
    captured = capsys.readouterr()
    summary = json.loads(captured.out)
    assert summary["frames"] == 0 and summary["lossless"] is False
    assert "no frame seen" in captured.err


def test_bad_log_start_is_one_line(tmp_path, capsys):
    assert main(["sim", "--duration", "0.2", "--log", str(tmp_path / "x.log"), "--log-start", "yesterday"]) == 2
    assert "--log-start" in capsys.readouterr().err


@pytest.mark.skipif(shutil.which("log2asc") is None, reason="can-utils' log2asc is not installed")
def test_can_utils_log2asc_of_a_sim_log_gives_the_same_table(logs, tmp_path, capsys):
    """The wall-clock stamps make can-utils' log2asc write one header (at t = 0 it repeated the ASC
    header before every frame of the first second, and `dataset` lost rows)."""
    converted = tmp_path / "log2asc.asc"
    subprocess.run(["log2asc", "-I", str(logs[".log"]), "-O", str(converted), "can0", "can1"], check=True,
                   timeout=60)
    assert converted.read_text().count("\ndate ") + converted.read_text().startswith("date ") == 1
    tables = {}
    for name, path in (("log", logs[".log"]), ("asc", converted)):
        assert main(["dataset", str(path), "-c", str(DEFAULT_CONFIG), "-o", str(tmp_path / f"{name}.npz")]) == 0
        tables[name] = np.load(tmp_path / f"{name}.npz")
    capsys.readouterr()
    assert len(tables["asc"]["t"]) == len(tables["log"]["t"])
    for column in ("command_in", "measured_angle", "speed", "valid"):
        np.testing.assert_allclose(tables["asc"][column], tables["log"][column], atol=1e-9)


def test_mf4_without_asammdf_is_one_line_not_a_traceback(logs, tmp_path, config, monkeypatch, capsys):
    """python-can's MF4 reader and writer need asammdf (an optional package): without it, one line."""
    import can.io.mf4

    monkeypatch.setattr(can.io.mf4, "asammdf", None)
    with pytest.raises(UserError, match=r"drive\.mf4: reading \.mf4 needs asammdf"):
        decode_log(logs[".mf4"], config, roles=["command_in", "measured_angle"])
    assert main(["sim", "--duration", "0.2", "--log", str(tmp_path / "new.mf4")]) == 2
    assert "needs asammdf" in capsys.readouterr().err and not (tmp_path / "new.mf4").exists()
