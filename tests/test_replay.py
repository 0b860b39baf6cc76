"""`dbw-gateway replay`: recorded simulator drives through the real gateway loop.

A drive recorded with the configured (compensating) gateway in the loop, replayed through a gateway
built from the same config, must send exactly what was sent, cycle by cycle; the same drive recorded
in pass-through, replayed with the compensating config, must differ where the gateway compensates.
`--realtime` plays a log onto buses at its own pace with a gateway running in its own threads.
"""

from __future__ import annotations

import csv
import json
import math
import uuid

import can
import pytest
import yaml

from dbw_gateway.cli import main
from dbw_gateway.config import load_config
from dbw_gateway.learn.canlog import resolve_channels
from dbw_gateway.learn.logfile import read_log_frames, sorted_channels
from dbw_gateway.loop import build_gateway
from dbw_gateway.replay import _Decoder, replay_realtime, split_log

from .conftest import DEFAULT_CONFIG
from .support_config import REPO, config_data, write_config


@pytest.fixture(scope="module")
def compensating_config(tmp_path_factory):
    """The repository's config and model with the full correction from the first cycle (no gain
    adaptation, which starts at g = 0 and would pass 12 s through unchanged)."""
    data = yaml.safe_load(DEFAULT_CONFIG.read_text())
    data["dbc"] = str(REPO / "dbc" / "dbw_steering.dbc")
    data["model"]["path"] = str(REPO / "models" / "tdnn_default.onnx")
    data["adaptation"] = {"enabled": False}
    return write_config(tmp_path_factory.mktemp("config") / "compensating.yaml", data)


@pytest.fixture(scope="module")
def drives(tmp_path_factory, compensating_config):
    """12 s of the double lane change, logged with the compensating gateway and in pass-through."""
    out = tmp_path_factory.mktemp("drives")
    for name, gateway in (("compensated", "config"), ("passthrough", "passthrough")):
        assert main(["sim", "--config", str(compensating_config), "--duration", "12", "--gateway", gateway,
                     "--seed", "3", "--log", str(out / f"{name}.blf")]) == 0
    return out


def rows(path):
    with path.open() as handle:
        return list(csv.DictReader(handle))


def value(text: str) -> float:
    return float(text) if text else math.nan


def test_replaying_a_compensated_drive_sends_what_was_sent(drives, compensating_config, tmp_path, capsys):
    capsys.readouterr()
    output, telemetry = tmp_path / "replay.csv", tmp_path / "replay.jsonl"
    assert main(["replay", str(drives / "compensated.blf"), "-c", str(compensating_config), "-o", str(output),
                 "--telemetry", str(telemetry)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["commands"] == 240 and summary["compared"] == 240       # 12 s at 20 Hz
    assert summary["max_abs_difference_rad"] == 0.0
    table = rows(output)
    assert [r["mode"] for r in table].count("PI") + [r["mode"] for r in table].count("PD") > 200
    assert all(value(r["u_replay"]) == value(r["u_sent"]) for r in table)
    compensating = [r for r in table if r["mode"] in ("PI", "PD")]
    assert max(abs(value(r["u_replay"]) - value(r["u2"])) for r in compensating) > 1e-3
    records = [json.loads(line) for line in telemetry.read_text().splitlines()]
    assert len(records) == 240 and [r["seq"] for r in records] == list(range(240))
    assert {r["v"] for r in records} == {"1.2"} and len({r["session"] for r in records}) == 1
    # the record's u before the DBC's 0.1° quantisation of the frame
    assert [r["u"] for r in records] == pytest.approx([value(r["u_replay"]) for r in table],
                                                     abs=math.radians(0.05) + 1e-12)


def test_replaying_a_passthrough_drive_with_the_model_differs_where_it_compensates(drives, compensating_config,
                                                                                  tmp_path, capsys):
    capsys.readouterr()
    output = tmp_path / "replay.csv"
    assert main(["replay", str(drives / "passthrough.blf"), "-c", str(compensating_config), "-o", str(output)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["compared"] == 240 and summary["max_abs_difference_rad"] > 1e-3
    for row in rows(output):
        assert value(row["u_sent"]) == value(row["u2"])         # pass-through sent the planner's command
        if row["mode"] == "passthrough":
            assert value(row["u_replay"]) == value(row["u2"])


def test_replay_refuses_to_overwrite_and_names_bad_input(drives, tmp_path, capsys):
    output = tmp_path / "exists.csv"
    output.write_text("keep")
    assert main(["replay", str(drives / "passthrough.blf"), "-c", str(DEFAULT_CONFIG), "-o", str(output)]) == 2
    assert "file exists" in capsys.readouterr().err and output.read_text() == "keep"
    assert main(["replay", str(tmp_path / "none.blf"), "-c", str(DEFAULT_CONFIG), "-o", str(tmp_path / "o.csv")]) == 2
    assert "log file not found" in capsys.readouterr().err


def test_realtime_replay_plays_the_log_to_a_running_gateway(drives, tmp_path):
    tag = uuid.uuid4().hex[:8]
    data = config_data(None, planner_channel=f"rp-{tag}", vehicle_channel=f"rv-{tag}")   # pass-through
    config = load_config(write_config(tmp_path / "pt.yaml", data))
    read = read_log_frames(drives / "passthrough.blf")
    decoder = _Decoder(config)
    channels = resolve_channels(None, sorted_channels(read.channels))
    inputs = split_log(read.frames, read.channels, channels, decoder.key("command_in"),
                       decoder.key("command_out"), shared=False)
    inputs.fed = [item for item in inputs.fed if item[1].timestamp - read.frames[0].timestamp < 2.0]
    gateway = build_gateway(config, planner_bus=can.Bus(interface="virtual", channel=f"rp-{tag}"),
                            vehicle_bus=can.Bus(interface="virtual", channel=f"rv-{tag}"))
    gateway.start()
    planner = can.Bus(interface="virtual", channel=f"rp-{tag}")
    vehicle = can.Bus(interface="virtual", channel=f"rv-{tag}")
    try:
        result = replay_realtime(inputs, config, planner, vehicle)
    finally:
        gateway.close()
        planner.shutdown()
        vehicle.shutdown()
    assert len(result.rows) == 40                                   # 2 s of 20 Hz commands
    replayed = [r for r in result.rows if math.isfinite(r.u_replay)]
    assert len(replayed) >= 30                                       # paced sends; a loaded machine misses some
    assert all(r.u_replay == r.u2 for r in replayed)                 # pass-through forwards u2 as it is


def test_realtime_replay_cli_against_the_daemon(tmp_path):
    """`replay --realtime` plays a 3 s drive onto python-can-remote buses, `dbw-gateway run` (pass-through)
    in between as its own process; every planner command comes back unchanged."""
    import subprocess

    from .support_daemon import GATEWAY, RemoteCanServer, stop_process, wait_until

    log = tmp_path / "short.log"
    assert main(["sim", "--duration", "3", "--seed", "4", "--log", str(log)]) == 0
    planner, vehicle = RemoteCanServer(tmp_path), RemoteCanServer(tmp_path)
    data = config_data(None)
    data["buses"] = {"planner": {"interface": "remote", "channel": planner.url},
                     "vehicle": {"interface": "remote", "channel": vehicle.url}}
    config = write_config(tmp_path / "remote.yaml", data)
    daemon_log = tmp_path / "run.log"
    with daemon_log.open("w") as handle:
        daemon = subprocess.Popen([*GATEWAY, "run", "--config", str(config)], stdout=handle,
                                  stderr=subprocess.STDOUT, cwd=REPO)
    try:
        wait_until(lambda: "running: planner" in daemon_log.read_text(), 60.0, "the gateway running")
        output = tmp_path / "replay.csv"
        proc = subprocess.run([*GATEWAY, "replay", str(log), "-c", str(config), "--realtime", "-o", str(output)],
                              cwd=REPO, capture_output=True, text=True, timeout=120)
    finally:
        stop_process(daemon)
        planner.stop()
        vehicle.stop()
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["mode"] == "realtime" and summary["commands"] == 60        # 3 s of 20 Hz
    assert summary["compared"] >= 45 and summary["max_abs_difference_rad"] == 0.0    # a loaded machine may miss a few
    replayed = [r for r in rows(output) if r["u_replay"]]
    assert all(value(r["u_replay"]) == value(r["u2"]) for r in replayed)


def test_realtime_replay_with_no_gateway_on_the_buses_warns_and_fails(tmp_path, capsys):
    log = tmp_path / "one.log"
    assert main(["sim", "--duration", "1", "--log", str(log)]) == 0
    tag = uuid.uuid4().hex[:8]
    config = write_config(tmp_path / "alone.yaml", config_data(None, planner_channel=f"ap-{tag}",
                                                                vehicle_channel=f"av-{tag}"))
    capsys.readouterr()
    assert main(["replay", str(log), "-c", str(config), "--realtime", "-o", str(tmp_path / "r.csv")]) == 1
    captured = capsys.readouterr()
    assert json.loads(captured.out)["outputs"] == 0 and "no command came back" in captured.err
