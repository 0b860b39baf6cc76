"""Config input is bounded: size, nesting depth and alias expansion are capped, every error is one
line, no error formats a whole value, and a file of the maximum size parses in well under a second.

Each hostile file is the one the adversarial test used against `check`/`run` (issue 14): a YAML
alias bomb (9^8 leaves), 5,000 levels of nesting, a 10 MB file and a 2-million-item list.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from dbw_gateway.config_input import MAX_CONFIG_BYTES, MAX_DEPTH, MAX_NODES, MAX_SHOWN_CHARS, read_yaml, shown
from dbw_gateway.errors import UserError
from tests.test_config import REPO, config_data, error_model, write_config

GATEWAY = [sys.executable, "-m", "dbw_gateway.cli"]


def alias_bomb(levels: int = 8, fan: int = 9) -> str:
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    for i in range(1, levels + 1):
        lines.append(f"a{i}: &a{i} [" + ", ".join(f"*a{i - 1}" for _ in range(fan)) + "]")
    return "\n".join(lines) + f"\nschema: *a{levels}\n"


def max_size_bodies() -> list[tuple[str, str]]:
    """The slowest documents under the caps (shared with the benchmark)."""
    return [("values", "x: [" + ",".join(["0"] * (MAX_NODES - 10)) + "]\n"),
            ("blank_lines", "\n" * (MAX_CONFIG_BYTES - 10) + "x: 1\n"),
            ("scalar", "x: " + "a" * (MAX_CONFIG_BYTES - 16) + "\n"),
            ("comment", "# " + "c" * (MAX_CONFIG_BYTES - 16) + "\nx: 1\n")]


def run_check(path: Path, timeout: float = 60.0) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    proc = subprocess.run([*GATEWAY, "check", str(path)], capture_output=True, text=True, timeout=timeout,
                          cwd=REPO)
    return proc, time.monotonic() - t0


def one_line_error(proc: subprocess.CompletedProcess) -> str:
    assert proc.returncode == 2, proc.stderr[-2000:]
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert len(lines[0]) < 600
    return lines[0]


def test_alias_bomb_is_refused_quickly_in_one_short_line(tmp_path: Path) -> None:
    path = tmp_path / "bomb.yaml"
    path.write_text(alias_bomb())
    proc, elapsed = run_check(path)
    line = one_line_error(proc)
    assert f"{path}:" in line and "aliases expand to more than" in line
    assert elapsed < 10.0     # the interpreter's start dominates; the old code ran for > 30 s


def test_an_alias_bomb_inside_a_valid_key_is_refused_too(tmp_path: Path) -> None:
    path = write_config(tmp_path / "gw.yaml", config_data(error_model(tmp_path)))
    path.write_text(alias_bomb(levels=7).replace("schema:", "extra:") + path.read_text())
    with pytest.raises(UserError, match="aliases expand to more than"):
        read_yaml(path)


def test_deep_nesting_is_one_line_not_a_recursion_error(tmp_path: Path) -> None:
    path = tmp_path / "deep.yaml"
    path.write_text("schema: " + "[" * 5000 + "]" * 5000 + "\n")
    line = one_line_error(run_check(path)[0])
    assert f"nested deeper than {MAX_DEPTH} levels" in line and f"{path}:1" in line
    path.write_text("schema:\n" + "".join("  " * i + f"k{i}:\n" for i in range(1, 200)) + "  " * 200 + "v\n")
    assert f"nested deeper than {MAX_DEPTH} levels" in one_line_error(run_check(path)[0])


def test_an_oversized_file_is_refused_before_parsing(tmp_path: Path) -> None:
    path = tmp_path / "big.yaml"
    path.write_text("# " + "x" * (10 * 1024 * 1024) + "\nschema: 1\n")
    with pytest.raises(UserError, match=f"larger than {MAX_CONFIG_BYTES} bytes"):
        read_yaml(path)


def test_too_many_nodes_are_refused(tmp_path: Path) -> None:
    path = tmp_path / "list.yaml"
    path.write_text("schema: [" + ",".join(["0"] * (MAX_NODES + 10)) + "]\n")
    assert path.stat().st_size < MAX_CONFIG_BYTES
    with pytest.raises(UserError, match=f"more than {MAX_NODES} values"):
        read_yaml(path)


def test_files_at_the_caps_are_read() -> None:
    """Files just under each cap still load (the caps refuse only what no config needs); how long
    they take is measured by tests/bench/bench_config_input.py (tests don't time)."""
    for name, body in max_size_bodies():
        path = Path(f"/tmp/dbw-max-{name}.yaml")
        try:
            path.write_text(body)
            assert path.stat().st_size <= MAX_CONFIG_BYTES
            assert isinstance(read_yaml(path), dict), name
        finally:
            path.unlink(missing_ok=True)


def test_errors_never_format_a_whole_value(tmp_path: Path) -> None:
    data = config_data(error_model(tmp_path))
    data["schema"] = "s" * 30_000
    line = one_line_error(run_check(write_config(tmp_path / "gw.yaml", data))[0])
    assert "schema" in line and "…" in line
    data = config_data(error_model(tmp_path))
    data["telemetry"]["mode"] = "m" * 30_000
    line = one_line_error(run_check(write_config(tmp_path / "gw.yaml", data))[0])
    assert "telemetry.mode" in line


def test_shown_truncates() -> None:
    assert shown("abc") == "'abc'"
    long = shown("x" * 1000)
    assert len(long) == MAX_SHOWN_CHARS + 1 and long.endswith("…")
    assert shown([1] * 1000).startswith("[1, 1")
