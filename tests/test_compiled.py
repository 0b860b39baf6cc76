"""The compiled build (setup.py: the control cycle through mypyc) is the pure-Python one, to the bit.

Run by `make compiled-check` (CI), which builds the wheel, installs it apart and sets
DBW_GATEWAY_COMPILED to that folder; without it (a plain `make test`) these skip. The rest of the
cycle's tests run against the compiled build in the same make target.
"""

from __future__ import annotations

import importlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

COMPILED = os.environ.get("DBW_GATEWAY_COMPILED")
pytestmark = pytest.mark.skipif(not COMPILED, reason="the compiled build's check: `make compiled-check`")
REPO = Path(__file__).resolve().parents[1]


def _compiled_modules() -> tuple[str, ...]:
    """setup.py's list (read from its source: setup.py runs setup() when imported)."""
    text = (REPO / "setup.py").read_text()
    start = text.index("COMPILED_MODULES = (")
    end = text.index(")", start)
    return tuple(name.strip().strip('"') for name in text[start + len("COMPILED_MODULES = ("):end].split(",")
                 if name.strip())


def test_the_compiled_modules_are_what_is_imported():
    names = _compiled_modules()
    assert "core" in names and "safety" in names and len(names) >= 10
    for name in names:
        module = importlib.import_module(f"dbw_gateway.{name}")
        path = Path(module.__file__ or "")
        assert path.suffix == ".so" and Path(COMPILED or "") in path.parents, (name, path)


def test_the_build_is_named_as_compiled():
    # what the daemon's start-up line and the benchmarks' labels say (dbw_gateway.control_build)
    from dbw_gateway import control_build

    assert control_build() == "compiled"


def _full_gain_config(tmp_path: Path) -> Path:
    """The shipped config with the gain adaptation off (g = 1 from the first cycle: the correction is
    applied throughout, so the compiled compensator, gate and supervisor all act), paths absolute."""
    source = REPO / "config" / "gateway.yaml"
    data = yaml.safe_load(source.read_text())
    data["dbc"] = str((source.parent / data["dbc"]).resolve())
    data["model"]["path"] = str((source.parent / data["model"]["path"]).resolve())
    data["adaptation"]["enabled"] = False
    path = tmp_path / "gateway.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _sim(tmp_path: Path, name: str, compiled: bool) -> tuple[dict, bytes]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    if compiled:
        env["PYTHONPATH"] = str(COMPILED)
    trajectory = tmp_path / f"{name}.csv"
    code = ("import sys, dbw_gateway.core as c, dbw_gateway.cli as cli; print(c.__file__, file=sys.stderr); "
            "sys.exit(cli.main(sys.argv[1:]))")
    proc = subprocess.run([sys.executable, "-c", code, "sim", "--config", str(_full_gain_config(tmp_path)),
                           "--scenario", "dlc", "--seed", "3", "--gateway", "config", "--actuator", "eps", "--command-hz", "50", "--vehicle", "escort",
                           "--publish-lateral-error", "--trajectory", str(trajectory)],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.splitlines()[0].endswith(".so") == compiled, proc.stderr.splitlines()[0]
    metrics = json.loads(proc.stdout.strip().splitlines()[-1])
    for timing in ("realtime_factor", "wall_time_s"):
        metrics.pop(timing)
    return metrics, trajectory.read_bytes()


def test_a_closed_loop_with_the_configured_gateway_is_the_same_compiled_and_pure(tmp_path):
    """The DLC through the real loop with the shipped model (EPS, 50 Hz, the planner's lateral error):
    the same metrics and the same trajectory file, byte for byte (every column, u included)."""
    pure_metrics, pure_trajectory = _sim(tmp_path, "pure", compiled=False)
    compiled_metrics, compiled_trajectory = _sim(tmp_path, "compiled", compiled=True)
    assert compiled_metrics == pure_metrics
    assert compiled_trajectory == pure_trajectory
    assert pure_metrics["completed"]
    rows = np.genfromtxt(tmp_path / "pure.csv", delimiter=",", names=True)
    assert np.nanmax(np.abs(rows["u"] - rows["u2"])) > 0.01      # the correction was applied
