"""The loop on a real SocketCAN interface (vcan0), where one exists; skipped with the reason elsewhere.

Set one up with `sudo systemd/vcan-setup.sh` (one shared bus vcan0). The gateway then uses the
shared-bus layout: the planner sends SteeringCmdPlanner (0x164), the gateway emits SteeringCmd (0x064).
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from dbw_gateway.config import load_config
from dbw_gateway.loop import build_gateway
from tests.conftest import vcan0_problem
from tests.support_config import config_data, error_model, write_config

pytestmark = pytest.mark.vcan


PROBLEM = vcan0_problem()

# What the ECU reports (angle 5 deg at 36 km/h) and the planner commands (10 deg) every cycle:
# with kp 0.4 the loop sends 10 + 0.4·(10 − 5) = 12 deg.
REPORT_VALUES = {"ANGLE": 5.0, "CMD": 0.0, "TMODE": 0, "SPEED": 36.0, "TORQUE": 0.0, "ENABLED": 1, "OVERRIDE": 0,
                 "FLTPWR": 0, "FLTWDC": 0, "FLTBUS1": 0, "FLTBUS2": 0, "FLTCAL": 0, "TMOUT": 0}
COMMAND_VALUES = {"SCMD": 10.0, "EN": 1, "CLEAR": 0, "IGNORE": 0, "QUIET": 0, "CMD_TYPE": 0, "SVEL": 0}


def send_cycle(ecu, planner, report, command, count: int) -> None:
    """One cycle's inputs, report first: the ECU's SteeringReport on `ecu`, then the planner's
    `command` message (SteeringCmdPlanner on the shared bus, SteeringCmd on a split one) with COUNT
    `count` on `planner` (the same bus object when shared)."""
    import can

    ecu.send(can.Message(arbitration_id=report.frame_id, is_extended_id=False, data=report.encode(REPORT_VALUES)))
    planner.send(can.Message(arbitration_id=command.frame_id, is_extended_id=False,
                             data=command.encode({**COMMAND_VALUES, "COUNT": count})))


@pytest.mark.skipif(PROBLEM is not None, reason=f"vcan test skipped: {PROBLEM}")
def test_loop_on_vcan0_compensates_and_keeps_the_count(tmp_path: Path) -> None:
    import can

    data = config_data(error_model(tmp_path))
    data["buses"] = {"planner": {"interface": "socketcan", "channel": "vcan0"},
                     "vehicle": {"interface": "socketcan", "channel": "vcan0"}}
    data["roles"]["command_in"] = {"message": "SteeringCmdPlanner", "signal": "SCMD"}
    data["compensator"].update(kp=0.4, ki=0.0, kd=0.0)
    config = load_config(write_config(tmp_path / "vcan.yaml", data))
    db = config.database
    cmd_in, cmd_out = db.get_message_by_name("SteeringCmdPlanner"), db.get_message_by_name("SteeringCmd")
    report = db.get_message_by_name("SteeringReport")
    now = [0.0]
    loop = build_gateway(config, clock=lambda: now[0])   # opens vcan0 itself (one shared bus)
    peer = can.Bus(interface="socketcan", channel="vcan0")
    try:
        outs = []
        for k in range(10):
            now[0] += 0.05
            send_cycle(peer, peer, report, cmd_in, k)      # cmd_in: SteeringCmdPlanner, 0x164
            while loop.poll(timeout=0.05) == 0:
                pass
            while (msg := peer.recv(0.1)) is not None:
                if msg.arbitration_id == 0x064:
                    outs.append(cmd_out.decode(msg.data))
                    break
        assert [o["COUNT"] for o in outs] == list(range(10))
        assert outs[-1]["SCMD"] == pytest.approx(12.0, abs=0.05)
    finally:
        peer.shutdown()
        loop.close()


PROBLEM_SPLIT = PROBLEM or (None if Path("/sys/class/net/vcan1").exists()
                            else "no vcan1 interface (sudo systemd/vcan-setup.sh vcan0 vcan1)")


@pytest.mark.skipif(PROBLEM_SPLIT is not None, reason=f"vcan split-bus test skipped: {PROBLEM_SPLIT}")
def test_loop_between_vcan1_and_vcan0_bridges_and_compensates(tmp_path: Path) -> None:
    import can

    data = config_data(error_model(tmp_path))
    data["buses"] = {"planner": {"interface": "socketcan", "channel": "vcan1"},
                     "vehicle": {"interface": "socketcan", "channel": "vcan0"}}
    data["compensator"].update(kp=0.4, ki=0.0, kd=0.0)
    config = load_config(write_config(tmp_path / "vcan-split.yaml", data))
    cmd = config.database.get_message_by_name("SteeringCmd")
    report = config.database.get_message_by_name("SteeringReport")
    now = [0.0]
    loop = build_gateway(config, clock=lambda: now[0])
    planner = can.Bus(interface="socketcan", channel="vcan1")
    ecu = can.Bus(interface="socketcan", channel="vcan0")
    try:
        outs, reports_at_planner = [], 0
        for k in range(10):
            now[0] += 0.05
            send_cycle(ecu, planner, report, cmd, k)       # cmd: SteeringCmd, 0x064 on vcan1
            deadline = time.monotonic() + 1.0
            while not outs or outs[-1]["COUNT"] != k:
                assert time.monotonic() < deadline, "no compensated command on vcan0"
                loop.poll(timeout=0.01)
                while (msg := ecu.recv(0.0)) is not None:
                    if msg.arbitration_id == 0x064:
                        outs.append(cmd.decode(msg.data))
            while (msg := planner.recv(0.0)) is not None:
                reports_at_planner += msg.arbitration_id == 0x065
        assert [o["COUNT"] for o in outs] == list(range(10))
        assert outs[-1]["SCMD"] == pytest.approx(12.0, abs=0.05)
        assert reports_at_planner >= 9   # forwarded vehicle -> planner by the user-space bridge
    finally:
        planner.shutdown()
        ecu.shutdown()
        loop.close()
