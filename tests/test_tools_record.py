"""`record` against the real gateway publishing: complete files, rotation, gaps, restarts, refusals."""

from __future__ import annotations

import csv
import io
import json

import pytest

from dbw_gateway.errors import UserError
from dbw_gateway.telemetry import schema
from dbw_gateway.tools import record
from tests import telemetry_support as ts
from tests.telemetry_support import RawStream, ThreadedTool, cycle_record, endpoint, tool_args


def start_record(port: int, *argv: str) -> tuple[ThreadedTool, io.StringIO]:
    err = io.StringIO()
    args = tool_args(record, "--connect", endpoint(port), *argv)
    return ThreadedTool(record.run, args, err=err), err


def read_jsonl(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_record_jsonl_writes_every_cycle_at_the_nominal_rate_without_gaps(rig, tmp_path):
    out = tmp_path / "run.jsonl"
    tool, err = start_record(rig.port, "-o", str(out), "--key", "cycle", "--count", "60")
    assert rig.wait_for_subscriber()
    rig.drive(60)                          # 3 s of 20 Hz planner commands through the real loop
    assert tool.join() == 0
    rows = read_jsonl(out)
    assert [r["seq"] for r in rows] == list(range(60))
    assert {r["session"] for r in rows} == {rig.publisher.session_id}
    assert all(r["key"] == "dbw/sim/gateway/cycle" and isinstance(r["recv_unix"], float) for r in rows)
    assert set(schema.CYCLE_FIELDS) <= set(rows[0])
    assert f"record: 60 records (cycle 60) on dbw/sim/gateway/cycle -> {out}; gaps 0 (0 records missing), " \
           f"restarts 0" in err.getvalue()


def test_record_csv_has_the_documented_columns_and_one_file_per_key(rig, tmp_path):
    out = tmp_path / "run.csv"
    tool, err = start_record(rig.port, "-o", str(out), "--count", "30")   # every key: cycle and status
    assert rig.wait_for_subscriber()
    rig.drive(30)
    assert tool.join() == 0
    with out.open(newline="") as fh:
        cycles = list(csv.DictReader(fh))
    header = out.read_text().splitlines()[0].split(",")
    assert header[:2] == ["recv_unix", "key"]
    assert tuple(header[2:2 + len(schema.CYCLE_FIELDS)]) == schema.CYCLE_FIELDS
    status_file = tmp_path / "run.status.csv"
    with status_file.open(newline="") as fh:
        statuses = list(csv.DictReader(fh))
    assert len(cycles) + len(statuses) == 30 and statuses    # status at 5 Hz in the rig
    assert [int(r["seq"]) for r in cycles] == list(range(len(cycles)))
    assert all(r["mode"] in schema.KNOWN_MODES for r in cycles)
    assert float(cycles[-1]["speed"]) == pytest.approx(30 / 3.6)          # SI: m/s
    assert json.loads(statuses[-1]["passthrough"])["warming_up"] >= 1    # nested values as JSON
    assert "gaps 0" in err.getvalue()


def test_record_reports_an_injected_gap_and_counts_it(tmp_path):
    port = ts.free_port()
    stream = RawStream(port)
    out = tmp_path / "gap.jsonl"
    try:
        tool, err = start_record(port, "-o", str(out), "--key", "cycle", "--count", "17")
        assert stream.wait_for_subscriber()
        for seq in [*range(10), *range(13, 20)]:          # seq 10, 11, 12 lost on the way
            stream.put(cycle_record(seq))
        assert tool.join() == 0
    finally:
        stream.close()
    assert [r["seq"] for r in read_jsonl(out)] == [*range(10), *range(13, 20)]
    lines = err.getvalue().splitlines()
    assert "record: GAP dbw/sim/gateway/cycle: seq 9 -> 13, 3 record(s) missing" in lines
    assert "gaps 1 (3 records missing)" in lines[-1]


def test_record_survives_a_gateway_restart_and_reports_it_as_a_restart(rig, tmp_path):
    out = tmp_path / "restart.jsonl"
    tool, err = start_record(rig.port, "-o", str(out), "--key", "cycle", "--count", "20")
    assert rig.wait_for_subscriber()
    rig.drive(10)
    assert rig.wait_published()
    first = rig.publisher.session_id
    second = rig.restart_publisher().session_id
    assert rig.wait_for_subscriber()
    rig.drive(10)
    assert tool.join() == 0
    rows = read_jsonl(out)
    assert [(r["session"], r["seq"]) for r in rows] == (
        [(first, i) for i in range(10)] + [(second, i) for i in range(10)])
    text = err.getvalue()
    assert f"RESTART dbw/sim/gateway/cycle: gateway session {first} -> {second} (seq restarts at 0)" in text
    assert "GAP" not in text and "gaps 0 (0 records missing), restarts 1" in text


def test_record_refuses_major_version_2_once_and_keeps_recording_version_1(tmp_path):
    port = ts.free_port()
    stream = RawStream(port)
    out = tmp_path / "v2.jsonl"
    try:
        tool, err = start_record(port, "-o", str(out), "--key", "cycle", "--count", "3")
        assert stream.wait_for_subscriber()
        for seq in range(4):
            stream.put(cycle_record(seq, session="future", version="2.0"))
        for seq in range(3):
            stream.put(cycle_record(seq))
        assert tool.join() == 1
    finally:
        stream.close()
    assert [r["v"] for r in read_jsonl(out)] == [schema.SCHEMA_VERSION] * 3
    assert sum("'2.0' is not supported" in line for line in err.getvalue().splitlines()) == 1
    assert "refused 4 of an unknown schema version" in err.getvalue()


def test_record_rotates_by_size_between_records(rig, tmp_path):
    out = tmp_path / "rot.csv"
    tool, _ = start_record(rig.port, "-o", str(out), "--key", "cycle", "--count", "40", "--rotate-mb", "0.002")
    assert rig.wait_for_subscriber()
    rig.drive(40)
    assert tool.join() == 0
    files = sorted(tmp_path.glob("rot-*.csv"))
    assert len(files) >= 3 and not out.exists()
    assert [f.name for f in files] == [f"rot-{i:03d}.csv" for i in range(len(files))]
    seqs = []
    for f in files:
        with f.open(newline="") as fh:
            rows = list(csv.DictReader(fh))          # every file has its header and whole rows
        assert rows and all(r["key"] == "dbw/sim/gateway/cycle" for r in rows)
        seqs += [int(r["seq"]) for r in rows]
    assert seqs == list(range(40))
    assert all(f.stat().st_size < 2000 + 600 for f in files)     # rotated at the first row past 2 kB


def test_record_rotates_by_time(rig, tmp_path):
    out = tmp_path / "timed.jsonl"
    tool, _ = start_record(rig.port, "-o", str(out), "--key", "cycle", "--count", "40", "--rotate-s", "0.5")
    assert rig.wait_for_subscriber()
    rig.drive(40)                                            # 2 s at 20 Hz
    assert tool.join() == 0
    files = sorted(tmp_path.glob("timed-*.jsonl"))
    assert len(files) >= 3
    assert [r["seq"] for f in files for r in read_jsonl(f)] == list(range(40))


def test_record_will_not_overwrite_a_recording(tmp_path):
    out = tmp_path / "old.jsonl"
    out.write_text("precious\n")
    with pytest.raises(UserError, match="exists"):
        record.run(tool_args(record, "-o", str(out), "--connect", endpoint(ts.free_port()), "--duration", "0.1"),
                   err=io.StringIO())
    assert out.read_text() == "precious\n"


@pytest.mark.parametrize("argv, words", [
    (["-o", "run.txt"], "cannot tell the format"),
    (["-o", "/nonexistent-dir/run.csv"], "does not exist"),
])
def test_record_bad_output_is_a_user_error(tmp_path, argv, words):
    with pytest.raises(UserError, match=words):
        record.run(tool_args(record, *argv, "--connect", endpoint(ts.free_port()), "--duration", "0.1"),
                   err=io.StringIO())


def test_csv_warns_once_about_fields_that_do_not_fit_its_columns(tmp_path):
    err = io.StringIO()
    sink = record.CsvSink(tmp_path / "x.csv", None, None, False, err)
    sink.write("dbw/sim/gateway/cycle", cycle_record(0), 1.0)
    sink.write("dbw/sim/gateway/cycle", {**cycle_record(1), "new_field": 1}, 2.0)
    sink.write("dbw/sim/gateway/cycle", {**cycle_record(2), "new_field": 2}, 3.0)
    for f in sink.all_files():
        f.close()
    assert err.getvalue().count("new_field") == 1
    assert len((tmp_path / "x.csv").read_text().splitlines()) == 4
