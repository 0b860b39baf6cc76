"""The `dbw-gateway` front door: lazy dispatch, what `run` loads, and a command that does not import."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from dbw_gateway import cli
from tests.support_config import REPO, config_data, error_model, write_config
from tests.support_daemon import NotifyListener, wait_until

# Packages the vehicle's daemon must never load: they are the simulator, training, evaluation and
# the telemetry subscriber tools (and what they pull in).
FORBIDDEN_PREFIXES = ("dbw_gateway.sim", "dbw_gateway.learn", "dbw_gateway.evaluate", "dbw_gateway.tools")

# The child runs the real CLI `run` in its main thread; SIGUSR1 makes it write its sys.modules.
CHILD = textwrap.dedent("""
    import json, signal, sys
    from dbw_gateway import cli

    def dump(signum, frame):
        with open(sys.argv[1], "w") as f:
            json.dump(sorted(sys.modules), f)

    signal.signal(signal.SIGUSR1, dump)
    sys.exit(cli.main(["run", "--config", sys.argv[2]]))
""")


def _forbidden(modules: list[str]) -> list[str]:
    return [m for m in modules if any(m == p or m.startswith(p + ".") for p in FORBIDDEN_PREFIXES)]


@pytest.mark.slow
def test_run_imports_no_simulator_learning_evaluation_or_tools_module(tmp_path: Path) -> None:
    data = config_data(error_model(tmp_path), planner_channel="imp-planner", vehicle_channel="imp-vehicle")
    config = write_config(tmp_path / "gw.yaml", data)
    out = tmp_path / "modules.json"
    listener = NotifyListener()
    env = {**os.environ, "NOTIFY_SOCKET": listener.address}
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(out), str(config)], cwd=REPO, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        wait_until(lambda: listener.count("READY", "1") or proc.poll() is not None, 60.0, "READY=1")
        assert proc.poll() is None, proc.stdout.read() if proc.stdout else ""
        proc.send_signal(signal.SIGUSR1)
        wait_until(out.exists, 10.0, "the module list")
        wait_until(lambda: out.stat().st_size > 0, 10.0, "the module list written")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        listener.close()
    modules = json.loads(out.read_text())
    assert "dbw_gateway.daemon" in modules and "dbw_gateway.loop" in modules and "onnxruntime" in modules
    assert _forbidden(modules) == []


def test_only_the_named_command_module_is_imported() -> None:
    """`--help` and unknown words build the whole parser; a named command builds only its own."""
    assert cli.requested_command(["-v", "run", "--config", "x"]) == "run"
    assert cli.requested_command(["-vv", "check", "x"]) == "check"
    assert cli.requested_command(["--help"]) is None
    assert cli.requested_command(["nonsense"]) is None
    parser = cli.build_parser(("check",))
    choices = next(a for a in parser._actions if a.dest == "command").choices
    assert list(choices) == ["check"]


def test_a_command_whose_module_fails_to_import_is_an_error(monkeypatch, capsys) -> None:
    monkeypatch.setitem(cli.COMMANDS, "broken", "dbw_gateway.no_such_module")
    assert cli.main(["broken"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dbw-gateway broken: error:") and "no_such_module" in err[0]
    # --help lists every command, so it refuses too rather than leaving one out
    assert cli.main(["--help"]) == 2
    assert "no_such_module" in capsys.readouterr().err


def test_every_command_module_imports_and_registers_its_name() -> None:
    parser = cli.build_parser()
    choices = next(a for a in parser._actions if a.dest == "command").choices
    assert list(choices) == list(cli.COMMANDS)


def test_an_mf4_path_on_the_command_line_is_what_imports_asammdf() -> None:
    assert cli.names_an_mf4_log(["sim", "--log", "out/drive.MF4"])
    assert cli.names_an_mf4_log(["calibrate", "a.blf", "logs/b.mf4", "-c", "gw.yaml"])
    assert cli.names_an_mf4_log(["sim", "--log=run.mf4"])
    assert not cli.names_an_mf4_log(["sim", "--log", "drive.blf", "--scenario", "dlc"])
    assert not cli.names_an_mf4_log(["evaluate", "family", "-o", "reports/mf4-study"])


# Which of python-can's MF4 dependencies a command's process ends up with (a real CLI call in a child).
MF4_CHILD = textwrap.dedent("""
    import sys
    from dbw_gateway import cli
    code = cli.main(sys.argv[1:])
    print("asammdf", sys.modules.get("asammdf") is not None, "pandas", "pandas" in sys.modules, "exit", code)
""")


@pytest.mark.parametrize("log, imported", [("drive.blf", False), ("drive.mf4", True)])
def test_a_command_loads_asammdf_only_for_an_mf4_log(tmp_path: Path, log: str, imported: bool) -> None:
    """python-can imports asammdf, pandas and sympy whenever asammdf is installed (1-2.5 s of start-up):
    a command without an .mf4 path keeps them out; with one it reads and writes MF4 as before."""
    pytest.importorskip("asammdf")
    out = subprocess.run([sys.executable, "-c", MF4_CHILD, "sim", "--scenario", "straight", "--log",
                          str(tmp_path / log)], cwd=REPO, capture_output=True, text=True, timeout=120)
    last = out.stdout.strip().splitlines()[-1]
    assert last == f"asammdf {imported} pandas {imported} exit 0", out.stdout + out.stderr
    assert (tmp_path / log).stat().st_size > 0
