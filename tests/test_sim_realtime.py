"""Real-time simulator: in-process against the gateway's threads, and as its own process against the
real `dbw-gateway run` daemon over python-can-remote (hardware-in-the-loop emulation)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import can
import numpy as np
import pytest
from can.util import channel2int

from dbw_gateway.config import load_config
from dbw_gateway.learn.canlog import read_frames
from dbw_gateway.loop import build_gateway
from dbw_gateway.sim.plant import SimSettings
from dbw_gateway.sim.realtime import run_realtime
from dbw_gateway.sim.scenarios import get_scenario
from tests.conftest import vcan0_problem
from tests.support_config import REPO, config_data, write_config
from tests.support_daemon import run_daemon

from .conftest import DEFAULT_CONFIG

VCAN_PROBLEM = vcan0_problem()


def test_realtime_run_against_the_gateway_threads_on_virtual_buses(tmp_path):
    config = load_config(DEFAULT_CONFIG, validate_model=False)
    planner_channel, vehicle_channel = f"rt-{tmp_path.name}-p", f"rt-{tmp_path.name}-v"
    gw_planner = can.Bus(interface="virtual", channel=planner_channel)
    gw_vehicle = can.Bus(interface="virtual", channel=vehicle_channel)
    sim_planner = can.Bus(interface="virtual", channel=planner_channel)
    sim_vehicle = can.Bus(interface="virtual", channel=vehicle_channel)
    gateway = build_gateway(config, planner_bus=gw_planner, vehicle_bus=gw_vehicle)
    gateway.start()
    try:
        result = run_realtime(get_scenario("dlc"), SimSettings(seed=0, max_duration_s=1.5), sim_planner,
                              sim_vehicle, log_path=tmp_path / "rt.log")
    finally:
        gateway.stop()
        for bus in (gw_planner, gw_vehicle, sim_planner, sim_vehicle):
            bus.shutdown()
    assert result.t[-1] == pytest.approx(1.5, abs=0.011)
    assert result.frames["planner_sent"] == 30
    # commands crossed the gateway thread to the ECU (the last one may still be in flight)
    assert result.frames["ecu_received"] >= 28
    assert np.mean(result.ecu_enabled[result.t > 0.5]) > 0.9
    assert result.frames["planner_received"] > 0.9 * result.frames["reports_sent"]
    channels = {channel2int(m.channel) for m in read_frames(tmp_path / "rt.log")}
    assert channels == {0, 1}


@pytest.mark.slow
def test_sim_process_drives_the_daemon_over_python_can_remote(tmp_path, servers, notify):
    planner, vehicle = servers
    data = config_data(None)
    data["buses"] = {"planner": {"interface": "remote", "channel": planner.url},
                     "vehicle": {"interface": "remote", "channel": vehicle.url}}
    config = write_config(tmp_path / "gateway.yaml", data)
    with run_daemon(config, tmp_path / "daemon.log", notify=notify) as daemon:
        sim = subprocess.run(
            [sys.executable, "-m", "dbw_gateway.cli", "sim", "--config", str(config), "--scenario", "dlc",
             "--realtime", "--duration", "3", "--log", str(tmp_path / "hil.log")],
            cwd=REPO, capture_output=True, text=True, timeout=60)
        assert sim.returncode == 0, sim.stderr
        summary = json.loads(sim.stdout.strip().splitlines()[-1])
        assert summary["sim_time_s"] == pytest.approx(3.0, abs=0.011)
        # every command went planner → remote server → daemon → remote server → ECU (the last may be
        # in flight when the run ends)
        assert summary["frames"]["planner_sent"] == 60
        assert summary["frames"]["ecu_received"] >= 58
        assert summary["ecu_engaged_share"] > 0.9
        assert summary["frames"]["planner_received"] > 0  # reports forwarded back by the daemon
        assert daemon.poll() is None


def test_realtime_buses_end_on_sigterm_and_are_given_back(tmp_path):
    """sim and replay --realtime open their buses with buses_until_sigterm: SIGTERM sets `stop` (the run
    ends as at its own end, outputs written); on leaving, the previous handler is back and both buses
    are shut down."""
    from dbw_gateway.wiring import buses_until_sigterm

    tag = os.urandom(4).hex()
    data = config_data(None, planner_channel=f"p-{tag}", vehicle_channel=f"v-{tag}")
    config = load_config(write_config(tmp_path / "gw.yaml", data), validate_model=False)
    previous = signal.getsignal(signal.SIGTERM)
    with buses_until_sigterm(config) as (planner_bus, vehicle_bus, stop):
        assert planner_bus is not vehicle_bus and not stop.is_set()
        assert signal.getsignal(signal.SIGTERM) is not previous
        os.kill(os.getpid(), signal.SIGTERM)
        assert stop.wait(5.0)
    assert signal.getsignal(signal.SIGTERM) is previous
    for bus in (planner_bus, vehicle_bus):
        with pytest.raises(can.CanOperationError):
            bus.send(can.Message(arbitration_id=0x123, data=b""))


@pytest.mark.vcan
@pytest.mark.skipif(VCAN_PROBLEM is not None, reason=f"vcan test skipped: {VCAN_PROBLEM}")
def test_realtime_run_on_vcan0_through_the_gateway(tmp_path):
    """Shared vcan0: the planner sends SteeringCmdPlanner, the gateway threads emit SteeringCmd."""
    from dbw_gateway.sim.runner import settings_from_config
    from dbw_gateway.wiring import open_buses

    data = config_data(None)
    data["buses"] = {"planner": {"interface": "socketcan", "channel": "vcan0"},
                     "vehicle": {"interface": "socketcan", "channel": "vcan0"}}
    data["roles"]["command_in"] = {"message": "SteeringCmdPlanner", "signal": "SCMD"}
    path = write_config(tmp_path / "vcan.yaml", data)
    config = load_config(path, validate_model=False)
    gateway = build_gateway(config)            # opens vcan0 itself
    planner_bus, vehicle_bus = open_buses(config)
    gateway.start()
    try:
        settings = settings_from_config(path, seed=0, max_duration_s=1.5)
        result = run_realtime(get_scenario("dlc"), settings, planner_bus, vehicle_bus)
    finally:
        gateway.close()
        planner_bus.shutdown()
    assert result.frames["ecu_received"] >= 28
    assert np.mean(result.ecu_enabled[result.t > 0.5]) > 0.9
