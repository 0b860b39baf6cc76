"""The tools as commands: `python -m dbw_gateway.tools.<name>` processes and `dbw-gateway telemetry <name>`."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from dbw_gateway.cli import main as gateway_main
from tests import telemetry_support as ts
from tests.telemetry_support import REPO, endpoint, reaped, wait_until


def tool_process(name: str, *argv: str, sigint: object = signal.default_int_handler) -> subprocess.Popen:
    """The tool as a process; `sigint` is this process's SIGINT disposition while it starts the tool.

    A caught SIGINT (the default here) gives the child the default disposition, however this test run
    was started; SIG_IGN is inherited across exec, as when a shell script starts a background job.
    """
    previous = signal.signal(signal.SIGINT, sigint)
    try:
        return subprocess.Popen([sys.executable, "-m", f"tools.{name}", *argv], cwd=REPO, text=True,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    finally:
        signal.signal(signal.SIGINT, previous)


def sigint_ignored(pid: int) -> bool:
    """Whether the process ignores SIGINT (its SigIgn mask in /proc)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigIgn:"):
            return bool(int(line.split()[1], 16) & (1 << (signal.SIGINT - 1)))
    raise AssertionError(f"/proc/{pid}/status has no SigIgn line")


@pytest.mark.parametrize("started", ["from a terminal", "as a script's background job"])
def test_record_process_flushes_while_running_and_ctrl_c_ends_it_with_a_summary(rig, tmp_path, started):
    out = tmp_path / "live.jsonl"
    inherited = signal.SIG_IGN if started == "as a script's background job" else signal.default_int_handler
    proc = tool_process("record", "-o", str(out), "--key", "cycle", "--config", str(rig.config_path),
                        sigint=inherited)
    with reaped(proc):
        assert rig.wait_for_subscriber(timeout=15.0)
        rig.drive(20)
        # on disk while the recorder still runs: a crash now would lose nothing of these
        assert wait_until(lambda: out.exists() and len(out.read_text().splitlines()) == 20, timeout=3.0)
        assert proc.poll() is None
        # the recorder catches SIGINT however it was started (a shell's ignore is not inherited into it)
        assert not sigint_ignored(proc.pid)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=30)   # a loaded machine: the Zenoh close can take seconds
    assert proc.returncode == 0, stderr
    assert "Traceback" not in stderr
    assert f"record: 20 records (cycle 20) on dbw/sim/gateway/cycle -> {out}; gaps 0" in stderr
    assert [json.loads(line)["seq"] for line in out.read_text().splitlines()] == list(range(20))


def test_echo_process_ends_on_sigterm_with_a_summary(rig):
    proc = tool_process("echo", "--connect", endpoint(rig.port), "--key", "cycle")
    with reaped(proc):
        assert rig.wait_for_subscriber(timeout=15.0)
        rig.drive(5)
        assert rig.wait_published()
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=30)   # a loaded machine: the Zenoh close can take seconds
    assert proc.returncode == 0, stderr
    assert len(stdout.splitlines()) == 5
    assert "echo: 5 records on dbw/sim/gateway/cycle" in stderr


def test_status_process_without_a_gateway_exits_1_with_one_line():
    port = ts.free_port()
    proc = subprocess.run([sys.executable, "-m", "dbw_gateway.tools.status", "--connect", endpoint(port), "--timeout", "0.3"],
                          cwd=REPO, capture_output=True, text=True, timeout=30)
    assert proc.returncode == 1
    assert proc.stderr.count("\n") == 1 and "no gateway answered" in proc.stderr


def test_a_bad_config_is_exit_2_and_one_line_for_python_m(tmp_path):
    config = tmp_path / "bad.yaml"
    config.write_text("telemetry: {vehicle: x}\n")
    proc = subprocess.run([sys.executable, "-m", "dbw_gateway.tools.echo", "--config", str(config)], cwd=REPO,
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 2
    assert proc.stderr == f"echo: error: {config}: telemetry.vehicle: unknown key (known: mode, enabled, vehicle_id, " \
                          f"key_prefix, listen, connect, multicast_scouting, status_period_s, required, zenoh_config)\n"


def test_dbw_gateway_telemetry_status_answers(rig, capsys):
    assert gateway_main(["telemetry", "status", "--connect", endpoint(rig.port), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["session"] == rig.publisher.session_id


def test_dbw_gateway_telemetry_errors(tmp_path, capsys):
    assert gateway_main(["telemetry", "status", "--connect", endpoint(ts.free_port()), "--timeout", "0.2"]) == 1
    assert "no gateway answered" in capsys.readouterr().err
    assert gateway_main(["telemetry", "record", "-o", str(tmp_path / "x.txt")]) == 2
    assert capsys.readouterr().err.startswith("dbw-gateway telemetry: error: ")
    assert gateway_main(["telemetry"]) == 2
    assert "echo" in capsys.readouterr().out


def test_echo_into_a_closed_pipe_stops_quietly(rig):
    proc = subprocess.Popen(f"{sys.executable} -m dbw_gateway.tools.echo --connect {endpoint(rig.port)} --key cycle | head -n 2",
                            shell=True, cwd=REPO, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    with reaped(proc):
        assert rig.wait_for_subscriber(timeout=15.0)
        rig.drive(10)
        stdout, stderr = proc.communicate(timeout=15)
    assert len(stdout.splitlines()) == 2
    assert "Traceback" not in stderr and "BrokenPipe" not in stderr
    assert "records on dbw/sim/gateway/cycle" in stderr     # ended through its summary
