"""`dbw-gateway cangw`: the Linux can-gw rules that forward every frame but the command IDs."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from dbw_gateway.cli import main
from dbw_gateway.config import load_config
from tests.support_config import config_data, write_config


def _socketcan_config(tmp_path: Path, planner: str = "can1", vehicle: str = "can0", **roles) -> Path:
    data = config_data(None)
    data["buses"] = {"planner": {"interface": "socketcan", "channel": planner},
                     "vehicle": {"interface": "socketcan", "channel": vehicle}}
    data["bridge"]["forward"] = False
    data["roles"].update(roles)
    return write_config(tmp_path / "car.yaml", data)


def test_cangw_prints_rules_for_a_split_socketcan_bus(tmp_path: Path, capsys) -> None:
    assert main(["cangw", "--config", str(_socketcan_config(tmp_path))]) == 0
    commands = [line for line in capsys.readouterr().out.splitlines() if not line.startswith("#")]
    assert commands == ["cangw -A -s can1 -d can0 -e -f '064~C00007FF'",
                        "cangw -A -s can0 -d can1 -e -f '064~C00007FF'"]


def test_cangw_excludes_each_command_id_in_its_direction(tmp_path: Path) -> None:
    from dbw_gateway.cangw import rules
    path = _socketcan_config(tmp_path, command_out={"message": "SteeringCmd", "signal": "SCMD"},
                             command_in={"message": "SteeringCmdPlanner", "signal": "SCMD"})
    planner_to_vehicle, vehicle_to_planner = rules(load_config(path, validate_model=False))
    assert planner_to_vehicle[-1] == "164~C00007FF" and planner_to_vehicle[3:6] == ["can1", "-d", "can0"]
    assert vehicle_to_planner[-1] == "064~C00007FF" and vehicle_to_planner[3:6] == ["can0", "-d", "can1"]


def test_cangw_on_one_shared_bus_has_nothing_to_do(tmp_path: Path, capsys) -> None:
    path = _socketcan_config(tmp_path, planner="can0", vehicle="can0",
                             command_in={"message": "SteeringCmdPlanner", "signal": "SCMD"})
    assert main(["cangw", "--config", str(path)]) == 0
    assert "nothing to forward" in capsys.readouterr().out


def test_cangw_refuses_non_socketcan_buses(tmp_path: Path, capsys) -> None:
    path = write_config(tmp_path / "gw.yaml", config_data(None))
    assert main(["cangw", "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert "buses.planner: cangw needs interface socketcan" in err and "virtual:dbw-planner" in err


@pytest.mark.skipif(shutil.which("cangw") is not None, reason="cangw is installed: --apply would change the host")
def test_cangw_apply_without_the_program(tmp_path: Path, capsys) -> None:
    assert main(["cangw", "--config", str(_socketcan_config(tmp_path)), "--apply"]) == 2
    assert "cangw program is not installed" in capsys.readouterr().err
