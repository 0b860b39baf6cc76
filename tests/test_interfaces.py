"""Bad values are refused before any work, in one line naming the option and the valid values;
Zenoh takes its own json5 file; the lockstep sim publishes telemetry; `run` says start and stop."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
import yaml
import zenoh

from dbw_gateway.cli import main
from dbw_gateway.config import load_config
from dbw_gateway.errors import UserError
from dbw_gateway.telemetry.zenoh_session import zenoh_config

from .support_config import EXAMPLE, REPO, free_port, write_config
from .telemetry_support import endpoint, wait_until


def one_line_error(capsys, argv: list[str]) -> str:
    try:
        rc = main(argv)
    except SystemExit as exc:    # argparse's own check of a value (its type= function)
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    return err


@pytest.mark.parametrize(("argv", "expected"), [
    (["sim", "--plot", "out.jpgx"], ["--plot", ".jpgx", ".png"]),
    (["sim", "--param", "speed=40"], ["--param speed", "speed_kmh"]),
    (["sim", "--param", "speed_kmh=fast"], ["--param speed_kmh=fast", "number"]),
    (["analyze", "delay", "x.npz", "-o", "out", "--step", "-1"], ["--step", "> 0"]),
    (["analyze", "delay", "x.npz", "-o", "out", "--max-shift", "0"], ["--max-shift", "> 0"]),
    (["telemetry", "echo", "--connect", "nonsense"], ["--connect", "nonsense", "tcp/127.0.0.1:7447"]),
    (["telemetry", "echo", "--connect", "tcp/127.0.0.1:99999"], ["--connect", "99999", "1..65535"]),
    (["telemetry", "plot", "--save", "x.bmpx", "--count", "1"], ["--save", ".bmpx", ".png"]),
])
def test_bad_values_are_one_line_naming_the_option(capsys, tmp_path, monkeypatch, argv, expected):
    monkeypatch.chdir(tmp_path)
    err = one_line_error(capsys, argv)
    for text in expected:
        assert text in err, err


def test_analyze_pca_on_a_log_says_it_wants_a_dataset(capsys, tmp_path):
    log = tmp_path / "dlc.blf"
    assert main(["sim", "--duration", "1", "--log", str(log)]) == 0
    capsys.readouterr()
    err = one_line_error(capsys, ["analyze", "pca", str(log), "-o", str(tmp_path / "p")])
    assert "dbw-gateway dataset" in err and "pickle" not in err


def test_a_mistyped_config_key_is_named_as_unknown(tmp_path):
    data = yaml.safe_load(EXAMPLE.read_text())
    data["dbc"] = str(REPO / "dbc" / "dbw_steering.dbc")
    data["model"] = None
    data["compensator"]["kpp"] = data["compensator"].pop("kp")
    with pytest.raises(UserError, match=r"compensator\.kpp: unknown key.*kp"):
        load_config(write_config(tmp_path / "typo.yaml", data))


def _config_with_telemetry(tmp_path, **telemetry) -> dict:
    data = yaml.safe_load(EXAMPLE.read_text())
    data["dbc"] = str(REPO / "dbc" / "dbw_steering.dbc")
    data["model"]["path"] = str(REPO / "models" / "tdnn_default.onnx")
    data["telemetry"].update(telemetry)
    return data


def test_zenoh_config_file_is_the_base_and_keeps_loopback_and_no_scouting(tmp_path):
    plain = tmp_path / "plain.json5"
    plain.write_text('{ // what a fleet sets: transport tuning, here the lease\n'
                     '  transport: { link: { tx: { lease: 12000 } } } }\n')
    data = _config_with_telemetry(tmp_path, zenoh_config="plain.json5")
    config = load_config(write_config(tmp_path / "gw.yaml", data))
    assert config.telemetry.zenoh_config == plain
    t = config.telemetry
    conf = zenoh_config(t.mode, t.listen, t.connect, t.multicast_scouting, t.zenoh_config)
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 12000          # the file's
    assert json.loads(conf.get_json("listen/endpoints")) == list(t.listen)      # loopback default kept
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False     # forced off
    assert json.loads(conf.get_json("scouting/gossip/enabled")) is False
    own = tmp_path / "own.json5"
    own.write_text(f'{{ listen: {{ endpoints: ["tcp/127.0.0.1:{free_port()}"] }}, '
                   '  scouting: { multicast: { enabled: true }, gossip: { enabled: true } } }')
    conf = zenoh_config("peer", ("tcp/127.0.0.1:7447",), (), False, own)
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is True      # the file says otherwise
    assert json.loads(conf.get_json("listen/endpoints")) != ["tcp/127.0.0.1:7447"]
    assert json.loads(conf.get_json("scouting/gossip/enabled")) is False        # never


@pytest.mark.parametrize(("text", "message"), [
    (None, "file not found"),
    ("{ listen: ", "telemetry.zenoh_config"),
])
def test_a_bad_zenoh_config_file_is_one_line(tmp_path, text, message):
    if text is not None:
        (tmp_path / "z.json5").write_text(text)
    data = _config_with_telemetry(tmp_path, zenoh_config="z.json5")
    with pytest.raises(UserError, match=message) as info:
        load_config(write_config(tmp_path / "gw.yaml", data))
    assert "\n" not in str(info.value)


def test_a_config_endpoint_port_out_of_range_is_refused(tmp_path):
    data = _config_with_telemetry(tmp_path, listen=["tcp/127.0.0.1:99999"])
    with pytest.raises(UserError, match=r"telemetry\.listen.*99999"):
        load_config(write_config(tmp_path / "gw.yaml", data))


def test_lockstep_sim_publishes_its_gateway_s_telemetry(tmp_path, capsys):
    """The test listens; the sim's gateway connects to it (so no record is sent before the link)."""
    port = free_port()
    data = _config_with_telemetry(tmp_path, listen=[], connect=[endpoint(port)], vehicle_id="simtest")
    config_path = write_config(tmp_path / "gw.yaml", data)
    conf = zenoh_config("peer", [endpoint(port)], [])
    records: list[dict] = []
    lock = threading.Lock()

    def on_sample(sample) -> None:
        with lock:
            records.append(json.loads(bytes(sample.payload.to_bytes())))

    with zenoh.open(conf) as session:
        subscriber = session.declare_subscriber("dbw/simtest/gateway/cycle", on_sample)
        assert main(["sim", "--config", str(config_path), "--duration", "20", "--gateway", "config",
                     "--publish-telemetry"]) == 0
        assert wait_until(lambda: len(records) > 10, timeout=5.0)
        subscriber.undeclare()
    summary = json.loads(capsys.readouterr().out)
    assert summary["sim_time_s"] == pytest.approx(20.0)
    with lock:
        assert {r["v"] for r in records} == {"1.2"} and len({r["session"] for r in records}) == 1
        seqs = np.array([r["seq"] for r in records])
    assert np.all(np.diff(seqs) > 0) and seqs.max() < 400             # 20 s of 20 Hz commands


def test_sim_without_telemetry_enabled_says_so(tmp_path, capsys):
    data = _config_with_telemetry(tmp_path, enabled=False)
    err = one_line_error(capsys, ["sim", "--config", str(write_config(tmp_path / "gw.yaml", data)),
                                  "--duration", "1", "--publish-telemetry"])
    assert "telemetry.enabled is false" in err


def test_run_logs_start_reload_and_stop_without_v(tmp_path):
    """journald gets the service's life: start, reload and stop at the default level (no -v), and no
    time stamp of its own under systemd (JOURNAL_STREAM set: the journal stamps each line)."""
    import os
    import signal
    import subprocess
    import sys
    import uuid

    from .support_config import config_data, error_model
    from .support_daemon import stop_process

    tag = uuid.uuid4().hex[:8]
    data = config_data(error_model(tmp_path), planner_channel=f"p-{tag}", vehicle_channel=f"v-{tag}")
    config = write_config(tmp_path / "gw.yaml", data)
    log = tmp_path / "run.log"
    with log.open("w") as handle:
        proc = subprocess.Popen([sys.executable, "-m", "dbw_gateway.cli", "run", "--config", str(config)],
                                stdout=handle, stderr=subprocess.STDOUT, cwd=REPO,
                                env={**os.environ, "JOURNAL_STREAM": "8:1234"})
    try:
        assert wait_until(lambda: "running: planner" in log.read_text(), timeout=30.0), log.read_text()
        proc.send_signal(signal.SIGHUP)
        assert wait_until(lambda: "reloaded" in log.read_text(), timeout=30.0), log.read_text()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0
    finally:
        stop_process(proc)
    lines = log.read_text().splitlines()
    running = [line for line in lines if line.startswith("INFO dbw_gateway.daemon: running: planner")]
    build = "compiled" if os.environ.get("DBW_GATEWAY_COMPILED") else "pure Python"
    assert running and running[0].endswith(f"control cycle {build}"), lines   # which build the car runs
    assert any("INFO dbw_gateway.daemon: stopped" in line for line in lines), lines
    assert not any(line[:4].isdigit() for line in lines)        # no asctime under the journal


def test_python_m_tools_has_the_same_one_line_errors():
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "dbw_gateway.tools.echo", "--connect", "tcp/127.0.0.1:99999"], cwd=REPO,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "--connect" in proc.stderr and "1..65535" in proc.stderr


def test_a_tool_takes_the_zenoh_file_but_keeps_its_own_endpoints(tmp_path):
    """A tool reading the gateway's json5 (its TLS, its credentials) must not listen where the gateway does."""
    import argparse

    from dbw_gateway.tools import common

    port = free_port()
    zfile = tmp_path / "fleet.json5"
    zfile.write_text(f'{{ listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }}, '
                     '  transport: { link: { tx: { lease: 12000 } } } }')
    data = _config_with_telemetry(tmp_path, zenoh_config="fleet.json5", listen=[f"tcp/127.0.0.1:{port}"])
    config = write_config(tmp_path / "gw.yaml", data)
    parser = argparse.ArgumentParser()
    common.add_connection_args(parser)
    target = common.resolve_target(parser.parse_args(["--config", str(config)]))
    assert target.zenoh_config == zfile and target.connect == (f"tcp/127.0.0.1:{port}",)
    conf = zenoh_config(target.mode, [], target.connect, target.multicast_scouting, target.zenoh_config,
                        own_endpoints=True)
    assert json.loads(conf.get_json("listen/endpoints")) == []
    assert json.loads(conf.get_json("connect/endpoints")) == [f"tcp/127.0.0.1:{port}"]
    assert json.loads(conf.get_json("transport/link/tx/lease")) == 12000
