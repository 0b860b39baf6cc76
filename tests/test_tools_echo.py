"""`echo` against the real gateway publishing on loopback Zenoh."""

from __future__ import annotations

import io
import json

import pytest

from dbw_gateway.telemetry import schema
from dbw_gateway.tools import echo
from tests import telemetry_support as ts
from tests.telemetry_support import RawStream, ThreadedTool, cycle_record, endpoint, tool_args


def start_echo(port: int, *argv: str) -> tuple[ThreadedTool, io.StringIO, io.StringIO]:
    out, err = io.StringIO(), io.StringIO()
    args = tool_args(echo, "--connect", endpoint(port), *argv)
    return ThreadedTool(echo.run, args, out=out, err=err), out, err


def test_echo_prints_every_record_with_the_chosen_fields(rig):
    tool, out, err = start_echo(rig.port, "--key", "cycle", "--fields", "u2,u,mode,reason", "--count", "20")
    assert rig.wait_for_subscriber()
    rig.drive(20)
    assert tool.join() == 0
    lines = out.getvalue().splitlines()
    assert len(lines) == 20
    for seq, line in enumerate(lines):
        key, number, u2, u, mode, reason = line.split(" ")
        assert (key, number) == ("dbw/sim/gateway/cycle", f"#{seq}")
        assert u2.startswith("u2=") and u.startswith("u=") and reason.startswith("reason=")
        assert mode in ("mode=PI", "mode=PD", "mode=passthrough")
    assert "echo: 20 records on dbw/sim/gateway/cycle; gaps 0 (0 records missing), restarts 0" in err.getvalue()


def test_echo_json_lines_and_degrees(rig):
    tool, out, _ = start_echo(rig.port, "--key", "cycle", "--json", "--count", "10")
    assert rig.wait_for_subscriber()
    rig.drive(10)
    assert tool.join() == 0
    records = [json.loads(line) for line in out.getvalue().splitlines()]
    assert [r["seq"] for r in records] == list(range(10))
    assert all(r["key"] == "dbw/sim/gateway/cycle" and r["v"] == schema.SCHEMA_VERSION for r in records)
    line = echo.format_line("k", records[-1], ("u2", "speed"), degrees=True)
    u2_deg = float(line.split()[2].removeprefix("u2="))
    assert u2_deg == pytest.approx(records[-1]["u2"] * 57.29577951308232, rel=1e-5)
    assert line.split()[3] == f"speed={records[-1]['speed']:.6g}"   # not an angle: unchanged


def test_echo_table_shows_the_latest_record_per_key(rig):
    tool, out, _ = start_echo(rig.port, "--table", "--count", "12")
    assert rig.wait_for_subscriber()
    rig.drive(10)
    rig.wait_published()
    rig.drive(2)
    assert tool.join() == 0
    text = out.getvalue()
    assert "dbw/sim/gateway/cycle  (" in text
    header = next(line for line in text.splitlines() if line.strip().startswith("seq") and "u2" in line)
    for column in ("seq", "u2", "e_hat", "u1", "u", "mode", "reason", "angle", "speed", "latency_s"):
        assert column in header.split()


def test_echo_survives_a_gateway_restart(rig):
    tool, out, err = start_echo(rig.port, "--key", "cycle", "--count", "16")
    assert rig.wait_for_subscriber()
    rig.drive(8)
    assert rig.wait_published()
    rig.restart_publisher()
    assert rig.wait_for_subscriber()      # the tool's session reconnected by itself
    rig.drive(8)
    assert tool.join() == 0
    numbers = [line.split()[1] for line in out.getvalue().splitlines()]
    assert numbers == [f"#{i}" for i in range(8)] * 2
    assert "RESTART dbw/sim/gateway/cycle" in err.getvalue() and "GAP" not in err.getvalue()
    assert "restarts 1" in err.getvalue()


def test_echo_refuses_a_major_version_2_record_once():
    port = ts.free_port()
    stream = RawStream(port)
    try:
        tool, out, err = start_echo(port, "--key", "cycle", "--count", "3")
        assert stream.wait_for_subscriber()
        for seq in range(5):
            stream.put(cycle_record(seq, version="2.0"))
        for seq in range(3):
            stream.put(cycle_record(seq, session="v1"))
        assert tool.join() == 1
    finally:
        stream.close()
    assert len(out.getvalue().splitlines()) == 3
    refusals = [line for line in err.getvalue().splitlines() if "'2.0' is not supported" in line]
    assert len(refusals) == 1
    assert "refused 5 of an unknown schema version" in err.getvalue()
