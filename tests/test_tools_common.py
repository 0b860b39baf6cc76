"""Shared tool logic: loss/restart detection, version refusal, where to connect."""

from __future__ import annotations

import io

import pytest

from dbw_gateway.errors import UserError
from dbw_gateway.telemetry import schema
from dbw_gateway.tools import common, echo
from tests.telemetry_support import cycle_record, tool_args

KEY = "dbw/sim/gateway/cycle"


def test_seq_tracker_accepts_a_clean_stream_joined_late():
    tracker = common.SeqTracker()
    events = [tracker.observe(KEY, cycle_record(seq)) for seq in range(40, 60)]
    assert events == [None] * 20
    assert (tracker.gaps, tracker.missing, tracker.restarts) == (0, 0, 0)


def test_seq_tracker_reports_and_counts_a_gap():
    tracker = common.SeqTracker()
    events = [tracker.observe(KEY, cycle_record(seq)) for seq in (0, 1, 2, 6, 7, 9)]
    reported = [e for e in events if e]
    assert reported == [f"GAP {KEY}: seq 2 -> 6, 3 record(s) missing", f"GAP {KEY}: seq 7 -> 9, 1 record(s) missing"]
    assert (tracker.gaps, tracker.missing) == (2, 4)


def test_seq_tracker_reports_a_restart_as_a_restart_not_a_gap():
    tracker = common.SeqTracker()
    for seq in range(5):
        tracker.observe(KEY, cycle_record(seq, session="a"))
    event = tracker.observe(KEY, cycle_record(0, session="b"))
    assert event == f"RESTART {KEY}: gateway session a -> b (seq restarts at 0)"
    assert tracker.observe(KEY, cycle_record(1, session="b")) is None
    assert (tracker.gaps, tracker.restarts, tracker.missed_after_restart) == (0, 1, 0)
    late = tracker.observe(KEY, cycle_record(4, session="c"))   # joined the new session late
    assert "its first 4 record(s) missed" in late and tracker.missed_after_restart == 4


def test_seq_tracker_keeps_keys_apart_and_flags_out_of_order():
    tracker = common.SeqTracker()
    tracker.observe(KEY, cycle_record(10))
    tracker.observe("dbw/sim/gateway/status", cycle_record(0))
    assert tracker.observe(KEY, cycle_record(11)) is None
    assert tracker.observe(KEY, cycle_record(11)) == f"OUT OF ORDER {KEY}: seq 11 after 11"
    assert tracker.out_of_order == 1 and tracker.gaps == 0


def test_decoder_refuses_an_unknown_major_once_and_counts_every_one():
    err = io.StringIO()
    decoder = common.RecordDecoder("echo", err)
    for seq in range(5):
        assert decoder.decode(KEY, schema.encode(cycle_record(seq, version="2.0"))) is None
    assert decoder.decode(KEY, schema.encode(cycle_record(5))) is not None
    assert decoder.decode(KEY, b"garbage") is None
    lines = err.getvalue().splitlines()
    assert decoder.refused == 5 and decoder.malformed == 1
    assert len([line for line in lines if "'2.0'" in line]) == 1
    assert lines[0].startswith("echo: dbw/sim/gateway/cycle: telemetry schema version '2.0' is not supported")


def test_target_defaults_to_the_gateway_on_loopback():
    target = common.resolve_target(tool_args(echo))
    assert target.connect == ("tcp/127.0.0.1:7447",)
    assert (target.mode, target.multicast_scouting, target.base_key) == ("peer", False, "dbw/sim/gateway")
    assert target.key(None, "**") == "dbw/sim/gateway/**"
    assert target.key("status", "**") == "dbw/sim/gateway/status"
    assert target.key("dbw/*/gateway/cycle", "**") == "dbw/*/gateway/cycle"


def test_target_from_a_gateway_config_file(tmp_path):
    config = tmp_path / "gw.yaml"
    config.write_text("schema: 1\ntelemetry:\n  vehicle_id: mkz2\n  key_prefix: fleet\n"
                      "  listen: ['tcp/0.0.0.0:7500', 'tcp/[::]:7501']\n  connect: ['tcp/127.0.0.1:7600']\n")
    target = common.resolve_target(tool_args(echo, "--config", str(config)))
    assert target.connect == ("tcp/127.0.0.1:7500", "tcp/[::1]:7501", "tcp/127.0.0.1:7600")
    assert target.base_key == "fleet/mkz2/gateway"
    # the command line wins over the file
    target = common.resolve_target(tool_args(echo, "--config", str(config), "--connect", "tcp/127.0.0.1:9",
                                              "--vehicle", "v9", "--scout", "--mode", "client"))
    assert target.connect == ("tcp/127.0.0.1:9",) and target.base_key == "fleet/v9/gateway"
    assert target.multicast_scouting and target.mode == "client"


def test_the_repository_config_is_read_as_the_gateway_reads_it(repo):
    from dbw_gateway.config import load_config
    ours = common.read_config_telemetry(repo / "config" / "gateway.yaml")
    assert ours == load_config(repo / "config" / "gateway.yaml", validate_model=False).telemetry


@pytest.mark.parametrize("text, words", [
    ("telemetry:\n  vehicle: x\n", "telemetry.vehicle: unknown key"),
    ("telemetry:\n  listen: tcp/127.0.0.1:1\n", "telemetry.listen: expected a list"),
    ("telemetry:\n  enabled: 'yes'\n", "telemetry.enabled: expected true or false"),
    ("telemetry: [1]\n", "telemetry: expected a mapping"),
    ("buses: {}\n", "no 'telemetry' section"),
    ("telemetry: {listen: [], connect: []}\n", "neither listen nor connect"),
    ("telemetry: {: :\n", "not valid YAML"),
])
def test_bad_config_files_are_one_line_user_errors(tmp_path, text, words):
    config = tmp_path / "bad.yaml"
    config.write_text(text)
    with pytest.raises(UserError) as info:
        common.resolve_target(tool_args(echo, "--config", str(config)))
    assert words in str(info.value) and str(config) in str(info.value)
    assert "\n" not in str(info.value)


def test_a_missing_config_file_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="cannot read"):
        common.resolve_target(tool_args(echo, "--config", str(tmp_path / "nope.yaml")))


def test_local_endpoint_maps_only_wildcards():
    assert common.local_endpoint("tcp/0.0.0.0:7447") == "tcp/127.0.0.1:7447"
    assert common.local_endpoint("tcp/[::]:7447") == "tcp/[::1]:7447"
    assert common.local_endpoint("tcp/127.0.0.1:7447") == "tcp/127.0.0.1:7447"


def test_close_session_closes_a_real_session_and_gives_up_on_one_that_hangs(monkeypatch, capsys):
    import threading

    from dbw_gateway.telemetry.zenoh_session import open_session

    session = open_session("peer", [], [], False, None, own_endpoints=True)
    assert common.close_session("echo", session) is True
    monkeypatch.setattr(common, "CLOSE_WAIT_S", 0.2)
    release = threading.Event()

    class Unanswered:                 # a close waiting on a peer that never answers
        def close(self) -> None:
            release.wait(10.0)

    try:
        assert common.close_session("record", Unanswered()) is False
    finally:
        release.set()
    assert "record: the Zenoh session did not close within 0.2 s; exiting without it" in capsys.readouterr().err
