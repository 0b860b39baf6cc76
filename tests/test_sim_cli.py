"""`dbw-gateway sim`: lockstep from the command line, logs by suffix, user errors as one line with exit 2."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from dbw_gateway.cli import main
from dbw_gateway.learn.canlog import read_frames
from tests.support_config import REPO


def run_cli(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(["sim", *argv])
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
def test_lockstep_run_writes_a_log_standard_tools_read(capsys, tmp_path, suffix):
    log = tmp_path / f"run{suffix}"
    trajectory = tmp_path / "run.csv"
    rc, out, err = run_cli(capsys, "--scenario", "straight", "--param", "length_m=120", "--seed", "2",
                           "--log", str(log), "--trajectory", str(trajectory), "--log-start", "2026-12-15T08:00:00Z")
    assert rc == 0, err
    summary = json.loads(out)
    assert summary["scenario"] == "straight" and summary["completed"] is True
    assert summary["frames"]["planner_sent"] > 200
    frames = read_frames(log)
    # every frame the sim sent or the ECU received is in the log: reports + u2 + u
    expected = summary["frames"]["reports_sent"] + summary["frames"]["planner_sent"] + \
        summary["frames"]["ecu_received"]
    assert len(frames) == expected
    assert frames[0].timestamp == pytest.approx(1_797_321_600.0)     # the --log-start, wall clock
    assert trajectory.read_text().startswith("t,x,y,yaw")


def test_lookahead_gain_and_tau_reach_the_run(capsys):
    rc, out, _ = run_cli(capsys, "--scenario", "dlc", "--lookahead-gain", "0.1")
    assert rc == 0
    unstable = json.loads(out)
    rc, out, _ = run_cli(capsys, "--scenario", "dlc")
    default = json.loads(out)
    # k = 0.1 s is past the stability margin with a 0.2 s delay: it leaves the course
    assert unstable["max_abs_lateral_error_m"] > 5 * default["max_abs_lateral_error_m"]
    # the same short look-ahead is stable when the actuator delay is short: the delay is what hurts
    rc, out, _ = run_cli(capsys, "--scenario", "dlc", "--lookahead-gain", "0.1", "--tau", "0.05")
    fast_actuator = json.loads(out)
    assert fast_actuator["completed"] is True
    assert fast_actuator["max_abs_lateral_error_m"] < 1.0


@pytest.mark.parametrize(("argv", "message"), [
    (["--param", "wibble=2"], "not a parameter of scenario dlc"),
    (["--param", "speed=40"], "speed_kmh=30.0"),
    (["--param", "speed_kmh=fast"], "expected a number"),
    (["--plot", "out.jpgx"], "figure format .jpgx unknown"),
    (["--param", "speed_kmh"], "expected KEY=VALUE"),
    (["--log", "/nonexistent-dir/x.blf"], "does not exist"),
    (["--log", "x.pcap"], "log format .pcap unknown"),
    (["--lookahead-gain", "-1"], "--lookahead-gain"),
    (["--tau", "0"], "--tau"),
    (["--duration", "-3"], "--duration"),
    (["--no-planner"], "--no-planner needs --realtime"),
    (["--config", "/nonexistent/gateway.yaml"], "config file not found"),
    (["--plot", "/nonexistent-dir/x.png"], "does not exist"),
])
def test_user_errors_are_one_line_and_exit_2(capsys, argv, message):
    rc, out, err = run_cli(capsys, "--scenario", "dlc", *argv)
    assert rc == 2
    assert message in err
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


def test_console_script_runs_as_a_process(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "dbw_gateway.cli", "sim", "--scenario", "uturn", "--model", "st",
                           "--log", str(tmp_path / "u.asc")], cwd=REPO, capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["completed"] is True
    assert (tmp_path / "u.asc").read_text().startswith("date ")


def test_plot_of_the_double_lane_change(capsys, tmp_path):
    figure = tmp_path / "dlc.png"
    rc, _, err = run_cli(capsys, "--scenario", "dlc", "--plot", str(figure))
    assert rc == 0, err
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert figure.stat().st_size > 20_000


def test_world_flags_reach_the_run_and_the_summary(capsys, tmp_path):
    log = tmp_path / "world.log"
    rc, out, err = run_cli(capsys, "--scenario", "dlc", "--vehicle", "vanagon", "--actuator", "eps",
                           "--planner", "stanley", "--setting", "1.0", "--command-hz", "50",
                           "--publish-lateral-error", "--duration", "4", "--log", str(log))
    assert rc == 0, err
    summary = json.loads(out)
    assert (summary["vehicle"], summary["actuator"], summary["planner"]) == ("vanagon", "eps", "stanley")
    assert summary["command_hz"] == 50.0 and summary["delay_s"] == 0.2
    ids = [f.arbitration_id for f in read_frames(log)]
    assert ids.count(0x2F0) == summary["frames"]["planner_sent"] // 2 > 150     # PlannerStatus at 50 Hz


@pytest.mark.parametrize(("argv", "message"), [
    (["--planner", "stanley", "--lookahead-gain", "0.3"], "--setting"),
    (["--setting", "-1"], "--setting"),
    (["--setting", "0.5", "--lookahead-gain", "0.3"], "disagree"),
])
def test_world_flag_mistakes_are_one_line_and_exit_2(capsys, argv, message):
    rc, out, err = run_cli(capsys, "--scenario", "dlc", *argv)
    assert rc == 2
    assert message in err and len(err.strip().splitlines()) == 1
