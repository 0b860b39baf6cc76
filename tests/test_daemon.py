"""The real `dbw-gateway run` process, driven over python-can-remote, with this test as systemd.

The test binds its own NOTIFY_SOCKET (a unix datagram socket), sets WATCHDOG_USEC and checks the
datagrams: READY=1, WATCHDOG=1, STATUS=, RELOADING=1, STOPPING=1. The buses are python-can-remote
servers on 127.0.0.1 (one per bus); a scripted planner and ECU in this process drive the gateway
at 20 Hz (helpers in tests/support_daemon.py).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import time
from contextlib import closing
from pathlib import Path

import pytest

from tests.support_config import (
    DBC,  # noqa: F401 - old import path, until every branch uses tests.support_*
    REPO,
    config_data,
    error_model,
    free_port,
    write_config,
)
from tests.support_daemon import (  # noqa: F401 - old import paths (REPORT ... stop_process), as above
    COMMAND,
    CYCLE_S,
    GATEWAY,
    KP,
    REPORT,
    Drive,
    NotifyListener,
    RemoteCanServer,
    gateway_config,
    run_daemon,
    start_gateway,
    stop_process,
    wait_until,
)

# servers (planner, vehicle) and notify: fixtures in tests/conftest.py


# ------------------------------------------------------------------------------------------ tests


@pytest.mark.slow
def test_ready_watchdog_status_and_clean_sigterm(tmp_path: Path, servers, notify) -> None:
    planner, vehicle = servers
    with run_daemon(gateway_config(tmp_path, planner, vehicle), tmp_path / "gw.log", notify=notify,
                    watchdog_usec=400_000) as proc, closing(Drive(planner, vehicle)) as drive:
        drive.wait_for_scmd(12.0)   # 10 + 0.4·(10 − 5): the model and compensator are in the loop
        wait_until(lambda: notify.count("WATCHDOG", "1") >= 3, 5.0, "three WATCHDOG=1 pings")

        def status_lines() -> list[str]:
            with notify._lock:
                return [m["STATUS"] for m in notify.messages if "STATUS" in m]
        wait_until(lambda: any("compensated" in s for s in status_lines()), 5.0, "a 1 Hz STATUS=")
        assert any("model tdnn-" in s and "out " in s for s in status_lines())
        # planner's COUNT arrives unchanged, in order
        counts = [d["COUNT"] for _, d in drive.at_ecu]
        assert counts == drive.sent_counts[drive.sent_counts.index(counts[0]):][:len(counts)]
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(15) == 0
    assert notify.count("STOPPING", "1") == 1
    assert notify.keys_in_order()[0] == "READY" and notify.keys_in_order()[-1] == "STOPPING"
    log = proc.log()
    assert "Traceback" not in log and "stopped" in log


@pytest.mark.slow
def test_sighup_keeps_the_old_config_on_error_and_switches_on_a_good_one(tmp_path: Path, servers, notify) -> None:
    planner, vehicle = servers
    config = gateway_config(tmp_path, planner, vehicle)
    good_text = config.read_text()
    with run_daemon(config, tmp_path / "gw.log", notify=notify, watchdog_usec=2_000_000) as proc, \
            closing(Drive(planner, vehicle)) as drive:
        drive.wait_for_scmd(12.0)

        # 1. a broken config (an unknown key): refused, the old one keeps running
        config.write_text(good_text.replace("kp: 0.4", "kp: 0.4\n  kq: 1.0"))
        proc.send_signal(signal.SIGHUP)
        wait_until(lambda: "reload refused" in proc.log(), 10.0, "reload refused")
        assert "compensator.kq: unknown key" in proc.log()
        wait_until(lambda: notify.count("READY", "1") >= 2, 5.0, "READY=1 after the refused reload")
        t = time.monotonic()
        time.sleep(0.5)
        assert proc.poll() is None
        recent = drive.scmd_since(t)
        assert len(recent) >= 5 and all(abs(v - 12.0) < 0.051 for v in recent), recent

        # 2. a broken model (sha256 pinned to something else): refused as well
        config.write_text(good_text.replace("sha256: null", "sha256: " + "ab" * 32))
        proc.send_signal(signal.SIGHUP)
        wait_until(lambda: "sha256 mismatch" in proc.log(), 10.0, "sha256 refusal")
        t = time.monotonic()
        time.sleep(0.3)
        assert all(abs(v - 12.0) < 0.051 for v in drive.scmd_since(t))

        # 3. a good config with another gain: switched to
        config.write_text(good_text.replace("kp: 0.4", "kp: 0.2"))
        proc.send_signal(signal.SIGHUP)
        drive.wait_for_scmd(11.0)     # 10 + 0.2·5
        assert proc.poll() is None
        assert notify.count("RELOADING", "1") == 3
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(15) == 0
    assert "reloaded" in proc.log()


@pytest.mark.slow
def test_a_bus_that_stays_away_is_waited_for_then_exit_3(tmp_path: Path, servers, notify) -> None:
    """Losing a bus no longer exits at once (issue 14: exit 1 into the start limit): the receive path
    re-opens it with back-off, the watchdog stays fed, STATUS= says so; after buses.wait_s, exit 3."""
    planner, vehicle = servers
    config = gateway_config(tmp_path, planner, vehicle)
    text = config.read_text().replace("buses:\n", "buses:\n  wait_s: 3.0\n", 1)
    config.write_text(text)
    with run_daemon(config, tmp_path / "gw.log", notify=notify, watchdog_usec=400_000) as proc:
        planner.stop()                      # the planner-side bus goes away for good
        wait_until(lambda: any("waiting" in m.get("STATUS", "") for m in list(notify.messages)), 10.0,
                   "STATUS= saying the gateway waits for the bus")
        pings = notify.count("WATCHDOG", "1")
        time.sleep(0.6)
        assert proc.poll() is None and notify.count("WATCHDOG", "1") > pings   # waiting, and alive
        assert proc.wait(20) == 3           # BusUnavailable: Restart=on-failure, not the config code
    log = proc.log()
    assert "buses.planner: unavailable for 3 s" in log and "Traceback" not in log


def test_abstract_notify_socket_gets_ready(tmp_path: Path, servers) -> None:
    planner, vehicle = servers
    with closing(NotifyListener(abstract=True)) as listener, \
            run_daemon(gateway_config(tmp_path, planner, vehicle), tmp_path / "gw.log", notify=listener) as proc:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(15) == 0
    assert listener.count("WATCHDOG") == 0   # no WATCHDOG_USEC: no pings


def test_run_refuses_a_bad_model_before_opening_buses(tmp_path: Path, notify) -> None:
    data = config_data(tmp_path / "missing.onnx")
    data["buses"] = {"planner": {"interface": "remote", "channel": "ws://127.0.0.1:1/"},
                     "vehicle": {"interface": "remote", "channel": "ws://127.0.0.1:1/"}}
    config = write_config(tmp_path / "gw.yaml", data)
    proc = subprocess.run([*GATEWAY, "run", "--config", str(config)], capture_output=True, text=True,
                          timeout=60, cwd=REPO, env={**os.environ, "NOTIFY_SOCKET": notify.address})
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"dbw-gateway run: error: {config}: model.path: model file not found: {tmp_path / 'missing.onnx'}"]
    assert notify.count("READY") == 0


def test_run_names_a_bus_that_cannot_open(tmp_path: Path) -> None:
    """A bus that is not there is waited for (buses.wait_s), then exit 3: not the config error's 2,
    so the unit restarts it (issue 14: a restart with the bus still down exited 2)."""
    data = config_data(error_model(tmp_path))
    port = free_port()   # nothing listens there
    data["buses"]["planner"] = {"interface": "remote", "channel": f"ws://127.0.0.1:{port}/"}
    data["buses"]["wait_s"] = 1.0
    config = write_config(tmp_path / "gw.yaml", data)
    proc = subprocess.run([*GATEWAY, "run", "--config", str(config)], capture_output=True, text=True,
                          timeout=60, cwd=REPO)
    assert proc.returncode == 3
    errors = [line for line in proc.stderr.splitlines() if "error:" in line]
    assert len(errors) == 1 and "buses: unavailable for 1 s" in errors[0], proc.stderr
    assert "buses.planner: cannot open remote:ws://127.0.0.1:" in errors[0]
    assert "Traceback" not in proc.stderr


def test_telemetry_that_cannot_open_does_not_stop_steering_when_not_required(tmp_path: Path, servers,
                                                                             notify) -> None:
    planner, vehicle = servers
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        config = gateway_config(tmp_path, planner, vehicle, telemetry_port=taken.getsockname()[1])
        config.write_text(config.read_text().replace("telemetry:\n", "telemetry:\n  required: false\n", 1))
        with run_daemon(config, tmp_path / "gw.log", notify=notify, watchdog_usec=400_000) as proc, \
                closing(Drive(planner, vehicle)) as drive:
            drive.wait_for_scmd(12.0)
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(15) == 0
    log = proc.log()
    assert "telemetry off (telemetry.required is false): telemetry: cannot open a Zenoh session" in log


def test_reload_refuses_bus_and_telemetry_changes(tmp_path: Path) -> None:
    import dataclasses

    from dbw_gateway.config import BusConfig, load_config
    from dbw_gateway.daemon import _check_reloadable
    from dbw_gateway.errors import UserError
    old = load_config(write_config(tmp_path / "gw.yaml", config_data(error_model(tmp_path))))
    _check_reloadable(old, dataclasses.replace(old, compensator=dataclasses.replace(old.compensator, kp=0.1)))
    with pytest.raises(UserError, match="buses: changed"):
        _check_reloadable(old, dataclasses.replace(old, vehicle_bus=BusConfig("virtual", "elsewhere")))
    with pytest.raises(UserError, match="telemetry: changed"):
        _check_reloadable(old, dataclasses.replace(old, telemetry=dataclasses.replace(old.telemetry,
                                                                                        vehicle_id="x")))


def test_status_line_names_the_most_frequent_passthrough_reason() -> None:
    from dbw_gateway.daemon import status_line
    status = {"frames_in": 10, "frames_out": 4, "frames_forwarded": 6, "frames_bad": 0, "compensated": 1,
              "cycles": 4, "model_id": "tdnn-abc", "passthrough": {"stale_reports": 0, "warming_up": 3}}
    assert status_line(status) == ("in 10 out 4 fwd 6 bad 0 compensated 1/4 passthrough-top warming_up "
                                   "model tdnn-abc")
    status.update(passthrough={"stale_reports": 0}, model_id=None)
    assert status_line(status).endswith("passthrough-top - model none")
