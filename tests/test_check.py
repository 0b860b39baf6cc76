"""`dbw-gateway check`: the one-screen summary, and a config error as one line with exit 2 (check and run)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from dbw_gateway.cli import main
from dbw_gateway.config import load_config
from tests.support_config import REPO, config_data, make_model, write_config


@pytest.fixture()
def good(tmp_path: Path) -> dict:
    return config_data(make_model(tmp_path))


def test_check_prints_a_summary(tmp_path: Path, good: dict, capsys) -> None:
    good["telemetry"]["enabled"] = True
    path = write_config(tmp_path / "gw.yaml", good)
    assert main(["check", str(path)]) == 0
    out = capsys.readouterr().out
    cfg = load_config(path)
    assert f"{path}: OK" in out
    assert cfg.model.model_id in out and "taps 8" in out and "tau 0.2 s" in out
    assert "kp 0.4" in out and "w0 2 deg/s" in out
    assert "schedule   full correction at every speed\n" in out
    assert "dbw/sim/gateway/cycle" in out and "0x064 SteeringCmd.SCMD" in out
    assert len(out.splitlines()) <= 24, "one screen"


def test_check_shows_the_gain_schedule(tmp_path: Path, good: dict, capsys) -> None:
    good["compensator"].update(gain_schedule_speed_kmh=[15, 25, 30, 40], gain_schedule_accel_m_s2=[0.5, 1.5])
    assert main(["check", str(write_config(tmp_path / "gw.yaml", good))]) == 0
    out = capsys.readouterr().out
    assert "schedule   u1 fades in 15->25 km/h, out 30->40 km/h; out as |dv/dt| grows 0.5->1.5 m/s^2" in out


def test_check_error_exits_2_with_one_line(tmp_path: Path, good: dict, capsys) -> None:
    good["model"]["sha256"] = "f" * 64
    path = write_config(tmp_path / "gw.yaml", good)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "sha256 mismatch" in err


@pytest.mark.parametrize("command", ["check", "run"])
def test_cli_process_exits_2_without_traceback(tmp_path: Path, good: dict, command: str) -> None:
    good["roles"]["speed"]["signal"] = "SPEEED"
    path = write_config(tmp_path / "gw.yaml", good)
    argv = [str(path)] if command == "check" else ["--config", str(path)]
    proc = subprocess.run([sys.executable, "-m", "dbw_gateway.cli", command, *argv],
                          capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "roles.speed: signal 'SPEEED'" in lines[0]
