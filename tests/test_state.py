"""The state file (gateway/state.py) and the online estimates surviving a restart of the loop."""

from __future__ import annotations

import json
import math
import os
import uuid
from pathlib import Path

import can
import pytest

from dbw_gateway.config import load_config
from dbw_gateway.loop import build_gateway
from dbw_gateway.online import DelayEstimate
from dbw_gateway.state import STATE_SCHEMA, StateStore
from tests.support_config import config_data, error_model, write_config

SHA = "ab" * 32


def store(path: Path | None, sha: str = SHA, vehicle: str = "car1") -> StateStore:
    s = StateStore(path, model_sha256=sha, vehicle_id=vehicle)
    s.load()
    return s


def test_round_trip_and_atomic_write(tmp_path):
    path = tmp_path / "state.json"
    first = store(path)
    first.update("online", {"delay_s": 0.21, "ce": 0.93})
    first.update("adaptation", {"g": 0.4})
    assert first.save() is True and first.saves == 1
    assert sorted(os.listdir(tmp_path)) == ["state.json"]          # no temporary file left behind
    data = json.loads(path.read_text())
    assert data["schema"] == STATE_SCHEMA and data["key"] == {"model_sha256": SHA, "vehicle_id": "car1"}
    second = store(path)
    assert second.loaded_from_file
    assert second.section("online") == {"delay_s": 0.21, "ce": 0.93} and second.section("adaptation") == {"g": 0.4}
    assert second.save() is False                                   # nothing changed: no write


@pytest.mark.parametrize("other", [dict(sha="cd" * 32), dict(vehicle="car2")])
def test_another_model_or_vehicle_starts_fresh(tmp_path, other):
    path = tmp_path / "state.json"
    first = store(path)
    first.update("online", {"delay_s": 0.21})
    first.save()
    fresh = store(path, **other)
    assert not fresh.loaded_from_file and fresh.section("online") == {}


@pytest.mark.parametrize("content", ["{not json", "[]", json.dumps({"schema": 99, "sections": {}}), ""])
def test_a_corrupt_file_is_a_fresh_start(tmp_path, content):
    path = tmp_path / "state.json"
    path.write_text(content)
    s = store(path)
    assert not s.loaded_from_file and s.section("online") == {}


def test_memory_only_writes_nothing(tmp_path):
    s = store(None)
    s.update("online", {"delay_s": 0.2})
    assert s.save() is False and s.section("online") == {"delay_s": 0.2}


def test_an_unwritable_place_is_counted_not_raised(tmp_path):
    s = store(tmp_path / "missing-dir" / "state.json")
    s.update("online", {"delay_s": 0.2})
    assert s.save() is False and s.save_errors == 1
    assert s.save() is False and s.save_errors == 2                 # still dirty: retried next time


def test_save_due_waits_for_the_save_period(tmp_path):
    s = store(tmp_path / "state.json")
    s.update("online", {"delay_s": 0.2})
    assert s.save_due(now=100.0) is True
    s.update("online", {"delay_s": 0.3})
    assert s.save_due(now=110.0) is False                           # < 30 s later
    assert s.save_due(now=131.0) is True


def _config(tmp_path: Path, state_path: Path | None):
    tag = uuid.uuid4().hex[:8]
    data = config_data(error_model(tmp_path), planner_channel=f"p-{tag}", vehicle_channel=f"v-{tag}")
    data["state"] = {"path": None if state_path is None else str(state_path)}
    return load_config(write_config(tmp_path / f"gw-{tag}.yaml", data)), tag


def _loop(config, tag):
    planner = can.Bus(interface="virtual", channel=f"p-{tag}")
    vehicle = can.Bus(interface="virtual", channel=f"v-{tag}")
    return build_gateway(config, planner, vehicle), (planner, vehicle)


def test_online_estimates_survive_a_restart_of_the_loop(tmp_path):
    path = tmp_path / "state.json"
    config, tag = _config(tmp_path, path)
    loop, buses = _loop(config, tag)
    loop.core.online.delay.estimate = DelayEstimate(0.34, 0.98, 40.0, True)
    loop.core.online.reason = loop.core.online.verdict()
    assert loop.core.online.reason == "delay_mismatch"          # the model's τ is 0.2 s
    loop.close()
    for bus in buses:
        bus.shutdown()
    assert json.loads(path.read_text())["sections"]["online"]["delay_s"] == 0.34
    again, buses = _loop(load_config(config.path), tag)           # a new process would do the same
    try:
        assert again.core.online.delay.estimate.delay_s == 0.34
        assert again.core.online.reason == "delay_mismatch"
        assert again.status()["online"]["delay_s"] == 0.34
    finally:
        again.close()
        for bus in buses:
            bus.shutdown()


def test_reload_with_the_same_model_keeps_the_running_estimators(tmp_path):
    from dbw_gateway.wiring import build_wiring
    config, tag = _config(tmp_path, tmp_path / "state.json")
    loop, buses = _loop(config, tag)
    try:
        online = loop.core.online
        online.delay.estimate = DelayEstimate(0.22, 0.97, 30.0, True)
        loop.swap(build_wiring(load_config(config.path)))
        assert loop.core.online is online and loop.core.online.delay.estimate.delay_s == 0.22
    finally:
        loop.close()
        for bus in buses:
            bus.shutdown()


def test_housekeeping_step_refreshes_and_saves(tmp_path):
    path = tmp_path / "state.json"
    config, tag = _config(tmp_path, path)
    loop, buses = _loop(config, tag)
    try:
        loop.housekeeping.step()
        assert loop.core.online.refreshes == 1
        assert math.isnan(loop.core.online.delay.estimate.delay_s)
    finally:
        loop.close()
        for bus in buses:
            bus.shutdown()
    assert path.exists()


def test_the_supervisors_gain_survives_a_restart_in_its_own_section(tmp_path):
    path = tmp_path / "state.json"
    config, tag = _config(tmp_path, path)
    loop, buses = _loop(config, tag)
    supervisor = loop.core.supervisor
    if not callable(getattr(supervisor, "state", None)):
        loop.close()
        for bus in buses:
            bus.shutdown()
        pytest.skip("no supervisor with a state in this configuration")
    saved = supervisor.state()
    loop.close()
    for bus in buses:
        bus.shutdown()
    assert json.loads(path.read_text())["sections"]["adaptation"] == json.loads(json.dumps(saved))
    again, buses = _loop(load_config(config.path), tag)
    try:
        assert again.core.supervisor.state() == saved
    finally:
        again.close()
        for bus in buses:
            bus.shutdown()
