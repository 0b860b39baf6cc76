"""TelemetryPublisher against real Zenoh sessions on loopback, fed by the real gateway loop."""

from __future__ import annotations

import json

import pytest

from dbw_gateway.errors import UserError
from dbw_gateway.telemetry import schema
from dbw_gateway.telemetry.publisher import DropOldestQueue, NullTelemetry, TelemetryPublisher, make_telemetry
from dbw_gateway.telemetry.settings import TelemetrySettings
from dbw_gateway.telemetry.zenoh_session import open_session, zenoh_config
from tests.telemetry_support import Collector, endpoint, free_port, wait_until


def settings_on(port: int, **overrides) -> TelemetrySettings:
    return TelemetrySettings(listen=(endpoint(port),), status_period_s=overrides.pop("status_period_s", 0.2),
                             **overrides)


# ----------------------------------------------------------------------------- the bounded queue

def test_drop_oldest_queue_keeps_the_newest_and_counts_what_it_drops():
    queue = DropOldestQueue(3)
    for i in range(5):
        queue.push(i)
    assert queue.dropped == 2
    assert queue.pop_all() == [2, 3, 4]
    assert len(queue) == 0 and queue.pop_all() == []
    queue.push(9)
    assert queue.pop_all() == [9] and queue.dropped == 2


def test_drop_oldest_queue_needs_room_for_one():
    with pytest.raises(ValueError):
        DropOldestQueue(0)


# ----------------------------------------------------------------------------- cycle records

def test_cycle_records_of_the_real_gateway_arrive_in_order_from_seq_0(rig):
    collector = Collector(rig.port)
    try:
        assert rig.wait_for_subscriber()
        rig.drive(25)
        assert rig.wait_published()
        assert wait_until(lambda: len(collector.records("cycle")) >= 25)
        cycles = collector.records("cycle")
    finally:
        collector.close()
    assert [r["seq"] for r in cycles] == list(range(25))
    assert {r["session"] for r in cycles} == {rig.publisher.session_id}
    assert all(r["v"] == schema.SCHEMA_VERSION for r in cycles)
    for record in cycles:
        assert set(schema.CYCLE_FIELDS) <= set(record)
        assert record["mode"] in schema.KNOWN_MODES
    # the scripted planner commands ±5 deg: the record carries SI radians
    assert max(abs(r["u2"]) for r in cycles) == pytest.approx(0.0872665, abs=2e-3)
    # the core's own verdicts travel unchanged: compensating after the 8-tap warm-up, and every
    # pass-through says why
    assert any(r["mode"] in ("PI", "PD") for r in cycles)
    assert all((r["reason"] == "") == (r["mode"] != "passthrough") for r in cycles)
    assert any(r["reason"] == "warming_up" for r in cycles[:8])


def test_a_new_publisher_is_a_new_session_starting_again_at_seq_0(rig):
    collector = Collector(rig.port)
    try:
        assert rig.wait_for_subscriber()
        rig.drive(5)
        assert rig.wait_published()
        first = rig.publisher.session_id
        rig.restart_publisher()
        assert rig.wait_for_subscriber()
        rig.drive(5)
        assert rig.wait_published()
        assert wait_until(lambda: len(collector.records("cycle")) >= 10)
        cycles = collector.records("cycle")
    finally:
        collector.close()
    assert [(r["session"] == first, r["seq"]) for r in cycles] == (
        [(True, i) for i in range(5)] + [(False, i) for i in range(5)])


def test_a_burst_beyond_the_queue_is_dropped_oldest_first_and_accounted(tmp_path):
    port = free_port()
    publisher = TelemetryPublisher(settings_on(port), queue_size=2)
    collector = Collector(port)
    try:
        assert wait_until(publisher.has_subscribers)
        for i in range(2000):
            publisher.publish_cycle({"t": float(i), "u": 0.0})
        assert wait_until(lambda: publisher.stats()["queued"] == 0)
        stats = publisher.stats()
        assert stats["cycle_seq"] == 2000
        assert stats["cycles_published"] + stats["dropped"] == 2000
        # synchronisation only: Zenoh itself may drop under a burst (congestion control DROP)
        wait_until(lambda: len(collector.records("cycle")) >= stats["cycles_published"], timeout=2.0)
        received = [r["seq"] for r in collector.records("cycle")]
    finally:
        collector.close()
        publisher.close()
    assert received == sorted(set(received))            # in order, no duplicates
    assert received[-1] == 1999                          # the newest always survives drop-oldest
    assert 2000 - len(received) >= stats["dropped"]      # every drop shows as a seq gap


def test_the_caller_may_reuse_its_record_dict(tmp_path):
    port = free_port()
    publisher = TelemetryPublisher(settings_on(port))
    collector = Collector(port)
    try:
        assert wait_until(publisher.has_subscribers)
        record = {"t": 0.0, "u": 0.0}
        for i in range(5):
            record["u"] = float(i)
            publisher.publish_cycle(record)
        assert wait_until(lambda: len(collector.records("cycle")) >= 5)
        assert [r["u"] for r in collector.records("cycle")] == [0.0, 1.0, 2.0, 3.0, 4.0]
        assert "seq" not in record   # the envelope is added to a copy
    finally:
        collector.close()
        publisher.close()


# ----------------------------------------------------------------------------- status

def test_periodic_status_carries_the_gateway_counters_and_the_publisher_counters(rig):
    collector = Collector(rig.port)
    try:
        assert rig.wait_for_subscriber()
        rig.drive(10)
        assert rig.wait_published()
        assert wait_until(lambda: any(s["frames_in"] >= 20 for s in collector.records("status")))
        status = collector.records("status")[-1]
        statuses = collector.records("status")
    finally:
        collector.close()
    seqs = [s["seq"] for s in statuses]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    assert set(schema.STATUS_FIELDS) <= set(status)
    assert status["frames_out"] == 10 and status["frames_bad"] == 0
    assert status["model_id"].startswith("tdnn-")
    assert status["drops"] == 0 and status["telemetry"]["cycles_published"] == 10
    assert status["passthrough"]["warming_up"] >= 1
    assert status["config"]["telemetry"]["keys"] == {"cycle": "dbw/sim/gateway/cycle",
                                                      "status": "dbw/sim/gateway/status"}
    assert status["config"]["gateway"]["compensator_enabled"] is True


def test_status_queryable_answers_a_fresh_status_with_the_config_summary(rig):
    rig.drive(4)
    assert rig.wait_published()
    session = open_session("peer", [], [endpoint(rig.port)])
    try:
        replies = [r.ok for r in session.get(rig.publisher.status_key, timeout=2.0) if r.ok is not None]
    finally:
        session.close()
    assert len(replies) == 1
    assert str(replies[0].key_expr) == "dbw/sim/gateway/status"
    answer = schema.decode(replies[0].payload.to_bytes())
    assert answer["session"] == rig.publisher.session_id and answer["seq"] == 0
    assert answer["frames_out"] == 4
    assert answer["config"]["telemetry"]["listen"] == [endpoint(rig.port)]
    assert answer["config"]["gateway"]["path"] == str(rig.config_path)


def test_a_failing_status_provider_is_reported_in_the_status_not_fatal():
    port = free_port()

    def broken() -> dict:
        raise RuntimeError("counters unavailable")

    publisher = TelemetryPublisher(settings_on(port), broken)
    collector = Collector(port)
    try:
        assert wait_until(lambda: len(collector.records("status")) >= 2)
        status = collector.records("status")[-1]
    finally:
        collector.close()
        publisher.close()
    assert status["status_error"] == "RuntimeError: counters unavailable"
    assert status["drops"] == 0


def test_provider_fields_cannot_forge_the_envelope():
    port = free_port()
    publisher = TelemetryPublisher(settings_on(port), lambda: {"v": "9.9", "seq": -5, "session": "fake",
                                                               "frames_in": 1})
    try:
        status = publisher.status(7)
    finally:
        publisher.close()
    assert (status["v"], status["seq"], status["session"]) == (schema.SCHEMA_VERSION, 7, publisher.session_id)
    assert status["frames_in"] == 1
    json.loads(schema.encode(status))


# ----------------------------------------------------------------------------- lifecycle

def test_close_is_idempotent_and_publishing_afterwards_is_a_no_op():
    publisher = TelemetryPublisher(settings_on(free_port()))
    publisher.publish_cycle({"t": 0.0})
    publisher.close()
    publisher.close()
    publisher.publish_cycle({"t": 1.0})
    assert publisher.stats()["cycle_seq"] == 1
    assert publisher.has_subscribers() is False


def test_close_flushes_what_was_queued():
    port = free_port()
    collector = Collector(port)
    publisher = TelemetryPublisher(settings_on(port))
    try:
        assert wait_until(publisher.has_subscribers)
        for i in range(20):
            publisher.publish_cycle({"t": float(i)})
        publisher.close()
        assert wait_until(lambda: len(collector.records("cycle")) == 20, timeout=2.0)
    finally:
        collector.close()


def test_a_port_in_use_is_a_user_error_naming_the_endpoint():
    port = free_port()
    first = TelemetryPublisher(settings_on(port))
    try:
        with pytest.raises(UserError) as info:
            TelemetryPublisher(settings_on(port))
    finally:
        first.close()
    message = str(info.value)
    assert endpoint(port) in message and "\n" not in message and "Address already in use" in message


def test_a_malformed_endpoint_is_a_user_error():
    with pytest.raises(UserError) as info:
        open_session("peer", ["tcp/127.0.0.1:notaport"], [])
    assert "tcp/127.0.0.1:notaport" in str(info.value)


def test_zenoh_config_names_only_our_endpoints_and_scouting_is_off_by_default():
    conf = json.loads(str(zenoh_config("peer", [endpoint(7447)], ["tcp/127.0.0.1:7448"])))
    assert conf["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"]   # not Zenoh's tcp/[::]:0 default
    assert conf["connect"]["endpoints"] == ["tcp/127.0.0.1:7448"]
    assert conf["scouting"]["multicast"]["enabled"] is False
    assert conf["mode"] == "peer"
    scouting = json.loads(str(zenoh_config("client", [], ["tcp/127.0.0.1:7448"], multicast_scouting=True)))
    assert scouting["scouting"]["multicast"]["enabled"] is True
    with pytest.raises(UserError):
        zenoh_config("router", [], [])


def test_null_telemetry_and_make_telemetry():
    null = make_telemetry(TelemetrySettings(enabled=False))
    assert isinstance(null, NullTelemetry)
    null.publish_cycle({"t": 0.0})
    assert null.stats()["published"] == 0 and not null.has_subscribers()
    null.close()
    null.close()
    real = make_telemetry(settings_on(free_port()), lambda: {})
    try:
        assert isinstance(real, TelemetryPublisher)
        assert set(real.stats()) == set(null.stats())    # the same interface
    finally:
        real.close()
