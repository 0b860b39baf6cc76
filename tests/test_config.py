"""Config validation: every mistake is one line naming the file and dotted key, exit 2, no traceback."""

from __future__ import annotations

import copy
import json
import math
import shutil
from pathlib import Path

import pytest

from dbw_gateway.config import load_config
from dbw_gateway.errors import UserError
from tests.support_config import (  # noqa: F401 - old import path, until every branch uses tests.support_config
    DBC,
    EXAMPLE,
    REPO,
    VEHICLE_EXAMPLE,
    config_data,
    error_model,
    free_port,
    make_model,
    write_config,
)


@pytest.fixture()
def model(tmp_path: Path) -> Path:
    return make_model(tmp_path)


@pytest.fixture()
def good(tmp_path: Path, model: Path) -> dict:
    return config_data(model)


@pytest.mark.parametrize("schedule", [[15, 25], [15, 25, 30, 40]])
def test_gain_schedule_loads_in_m_per_s(tmp_path: Path, good: dict, schedule: list) -> None:
    good["compensator"]["gain_schedule_speed_kmh"] = schedule
    cfg = load_config(write_config(tmp_path / "gw.yaml", good))
    assert cfg.compensator.gain_schedule_m_s == pytest.approx(tuple(v / 3.6 for v in schedule))


def test_accel_schedule_loads_in_m_per_s2(tmp_path: Path, good: dict) -> None:
    good["compensator"]["gain_schedule_accel_m_s2"] = [1, 2.5]
    cfg = load_config(write_config(tmp_path / "gw.yaml", good))
    assert cfg.compensator.gain_schedule_accel_m_s2 == (1.0, 2.5)


def test_the_shipped_default_is_the_tuned_one() -> None:
    """config/gateway.yaml carries what `dbw-gateway evaluate tune --stage gains` chose
    (reports/tune-gains; docs/evaluation.md)."""
    cfg = load_config(EXAMPLE)
    tuned = json.loads((REPO / "reports" / "tune-gains" / "tuning.json").read_text())["gains"]["chosen"]
    assert (cfg.compensator.kp, cfg.compensator.ki, cfg.compensator.kd) == (tuned["kp"], tuned["ki"], tuned["kd"])
    assert tuned["admissible"]
    assert cfg.compensator.gain_schedule_m_s == pytest.approx((15 / 3.6, 25 / 3.6, 30 / 3.6, 40 / 3.6))
    assert cfg.compensator.gain_schedule_accel_m_s2 == (0.5, 1.5)
    assert cfg.model is not None and cfg.model.pinned


def load_error(tmp_path: Path, data: dict) -> str:
    path = write_config(tmp_path / "gw.yaml", data)
    with pytest.raises(UserError) as info:
        load_config(path)
    message = str(info.value)
    assert "\n" not in message, "a config error is one line"
    return message


# ------------------------------------------------------------------------------------ good configs


def test_good_config_loads_in_si(tmp_path: Path, good: dict, model: Path) -> None:
    cfg = load_config(write_config(tmp_path / "gw.yaml", good))
    assert math.isclose(cfg.compensator.yaw_rate_threshold_rad_s, math.radians(2.0))
    assert math.isclose(cfg.limits.max_correction_rad, math.radians(60.0))
    assert math.isclose(cfg.limits.max_correction_rate_rad_s, math.radians(400.0))
    assert math.isclose(cfg.limits.max_command_rad, math.radians(470.0))
    assert cfg.compensator.kp == 0.4 and cfg.compensator.period_s == 0.05
    assert cfg.compensator.gain_schedule_m_s is None
    assert cfg.roles["speed"].si_factor == pytest.approx(1 / 3.6)
    assert cfg.roles["command_in"].frame_id == 0x064
    assert cfg.model is not None and cfg.model.path == model
    assert cfg.model.metadata.taps == 8 and not cfg.model.pinned
    assert cfg.model.model_id.startswith("tdnn-") and len(cfg.model.model_id) == len("tdnn-") + 12
    assert any("not pinned" in w for w in cfg.warnings)
    assert not cfg.shared_bus and not cfg.passthrough_only


def test_relative_paths_resolve_against_the_config_directory(tmp_path: Path) -> None:
    sub = tmp_path / "etc"
    (sub / "models").mkdir(parents=True)
    shutil.copy(DBC, sub / "steer.dbc")
    make_model(sub / "models")
    data = config_data(None)
    data["dbc"] = "steer.dbc"
    data["model"] = {"path": "models/model_0.onnx", "sha256": None}
    cfg = load_config(write_config(sub / "gw.yaml", data))
    assert cfg.dbc_path == (sub / "steer.dbc").resolve()
    assert cfg.model.path == (sub / "models" / "model_0.onnx").resolve()


def test_pinned_sha256_matches(tmp_path: Path, good: dict, model: Path) -> None:
    import hashlib
    good["model"]["sha256"] = hashlib.sha256(model.read_bytes()).hexdigest().upper()
    cfg = load_config(write_config(tmp_path / "gw.yaml", good))
    assert cfg.model.pinned and not any("not pinned" in w for w in cfg.warnings)


def test_null_model_is_a_deliberate_passthrough(tmp_path: Path) -> None:
    cfg = load_config(write_config(tmp_path / "gw.yaml", config_data(None)))
    assert cfg.model is None and cfg.passthrough_only
    assert any("pass-through" in w for w in cfg.warnings)


def test_one_shared_bus_with_distinct_ids(tmp_path: Path, good: dict) -> None:
    good["buses"]["vehicle"]["channel"] = good["buses"]["planner"]["channel"]
    good["roles"]["command_in"] = {"message": "SteeringCmdPlanner", "signal": "SCMD"}
    cfg = load_config(write_config(tmp_path / "gw.yaml", good))
    assert cfg.shared_bus and cfg.roles["command_in"].frame_id == 0x164


def test_python_can_options_pass_through(tmp_path: Path, good: dict) -> None:
    good["buses"]["vehicle"]["bitrate"] = 500000
    cfg = load_config(write_config(tmp_path / "gw.yaml", good))
    assert cfg.vehicle_bus.kwargs() == {"interface": "virtual", "channel": "dbw-vehicle", "bitrate": 500000}


def test_vehicle_socketcan_example_validates(tmp_path: Path) -> None:
    etc = tmp_path / "etc"
    (etc / "models").mkdir(parents=True)
    shutil.copy(VEHICLE_EXAMPLE, etc / "gateway.yaml")
    shutil.copy(DBC, etc / "dbw_steering.dbc")
    shutil.copy(make_model(tmp_path), etc / "models" / "tdnn_default.onnx")
    cfg = load_config(etc / "gateway.yaml")
    assert cfg.planner_bus.interface == "socketcan" and cfg.vehicle_bus.channel == "can0"
    assert not cfg.bridge.forward


# ------------------------------------------------------------------------------------------ errors


@pytest.mark.parametrize(("mutate", "expected"), [
    (lambda d: d.update(extra=1), "extra: unknown key"),
    (lambda d: d["compensator"].update(kpp=1.0), "compensator.kpp: unknown key"),
    (lambda d: d["roles"]["speed"].update(scale=2), "roles.speed.scale: unknown key"),
    (lambda d: d["telemetry"].update(listen_on=[]), "telemetry.listen_on: unknown key"),
    (lambda d: d["limits"].pop("staleness_s"), "limits.staleness_s: required key missing"),
    (lambda d: d.pop("bridge"), "bridge: required key missing"),
    (lambda d: d["compensator"].update(kp="abc"), "compensator.kp: expected a number"),
    (lambda d: d["compensator"].update(ki=True), "compensator.ki: expected a number"),
    (lambda d: d["compensator"].update(kp=-0.1), "compensator.kp: must be >= 0"),
    (lambda d: d["compensator"].update(kp=5.0), "compensator.kp: must be <= 2"),
    (lambda d: d["compensator"].update(enabled=True), "compensator.enabled: replaced by compensator.mode"),
    (lambda d: d["compensator"].update(mode="maybe"), "compensator.mode: expected one of on | shadow | off"),
    (lambda d: d["compensator"].pop("mode"), "compensator.mode: required key missing"),
    (lambda d: d.update(online={"min_ce": 2.0}), "online.min_ce: must be <= 1"),
    (lambda d: d.update(online={"delay_tolerance_s": 0}), "online.delay_tolerance_s: must be > 0"),
    (lambda d: d.update(online={"tolerance": 0.1}), "online.tolerance: unknown key"),
    (lambda d: d.update(state={"path": 3}), "state.path: expected a non-empty string"),
    (lambda d: d.update(state={"file": "x"}), "state.path: required key missing"),
    (lambda d: d["compensator"].update(period_s=0), "compensator.period_s: must be > 0"),
    (lambda d: d["compensator"].update(gain_schedule_speed_kmh=[25, 15]),
     "compensator.gain_schedule_speed_kmh: needs increasing speeds"),
    (lambda d: d["compensator"].update(gain_schedule_speed_kmh=20), "compensator.gain_schedule_speed_kmh: expected"),
    (lambda d: d["compensator"].update(gain_schedule_accel_m_s2=[2.0, 1.0]),
     "compensator.gain_schedule_accel_m_s2: needs 0 <= a_full < a_off"),
    (lambda d: d["compensator"].update(gain_schedule_accel_m_s2=[1, 2, 3]),
     "compensator.gain_schedule_accel_m_s2: expected [a_full, a_off]"),
    (lambda d: d["compensator"].update(gain_schedule_accel_m_s2=["a", 2]),
     "compensator.gain_schedule_accel_m_s2: expected [a_full, a_off]"),
    (lambda d: d["limits"].update(staleness_s=float("nan")), "limits.staleness_s: must be finite"),
    (lambda d: d["limits"].update(max_command_deg=600.0), "limits.max_command_deg: exceeds the range"),
    (lambda d: d["limits"].update(max_correction_deg=500.0), "limits.max_correction_deg: must not exceed"),
    (lambda d: d["vehicle"].update(steer_ratio=0), "vehicle.steer_ratio: must be > 0"),
    (lambda d: d.update(schema=2), "schema: this gateway reads schema 1"),
    (lambda d: d["buses"]["planner"].update(interface="nosuchcan"), "buses.planner.interface: 'nosuchcan'"),
    (lambda d: d["buses"]["planner"].update(bitrat=500000), "buses.planner.bitrat: unknown key"),
    (lambda d: d["buses"]["vehicle"].update(receive_own_messages=True), "buses.vehicle.receive_own_messages"),
    (lambda d: d["buses"].pop("vehicle"), "buses.vehicle: required key missing"),
    (lambda d: d["roles"].update(steering_wheel={"message": "SteeringReport", "signal": "ANGLE"}),
     "roles.steering_wheel: unknown role"),
    (lambda d: d["roles"].pop("speed"), "roles.speed: required role missing"),
    (lambda d: d["roles"]["torque"].update(message="NoSuchMessage"), "roles.torque: message 'NoSuchMessage'"),
    (lambda d: d["roles"]["torque"].update(signal="TORQ"), "roles.torque: signal 'TORQ' is not in message"),
    (lambda d: d["telemetry"].update(mode="router"), "telemetry.mode: expected 'peer' or 'client'"),
    (lambda d: d["telemetry"].update(listen=["127.0.0.1:7447"]), "telemetry.listen: not a Zenoh endpoint"),
    (lambda d: d["telemetry"].update(vehicle_id="a b"), "telemetry.vehicle_id: not a valid Zenoh key"),
    (lambda d: d["model"].update(sha256="abc"), "model.sha256: expected 64 hex digits"),
])
def test_each_mistake_is_one_line_naming_the_key(tmp_path: Path, good: dict, mutate, expected: str) -> None:
    data = copy.deepcopy(good)
    mutate(data)
    message = load_error(tmp_path, data)
    assert expected in message
    assert str(tmp_path) in message or "gw.yaml" in message


def test_shared_bus_with_equal_command_ids_is_refused(tmp_path: Path, good: dict) -> None:
    good["buses"]["vehicle"]["channel"] = good["buses"]["planner"]["channel"]
    message = load_error(tmp_path, good)
    assert "roles.command_out" in message and "distinct frame IDs" in message


def test_command_out_with_signals_the_planner_frame_lacks(tmp_path: Path, good: dict) -> None:
    good["roles"]["command_out"] = {"message": "SteeringReport", "signal": "CMD"}
    assert "roles.command_out" in load_error(tmp_path, good)


def test_missing_dbc(tmp_path: Path, good: dict) -> None:
    good["dbc"] = str(tmp_path / "nope.dbc")
    message = load_error(tmp_path, good)
    assert "dbc: file not found" in message and "nope.dbc" in message


def test_dbc_that_fails_strict_mode(tmp_path: Path, good: dict) -> None:
    text = DBC.read_text().replace(" SG_ EN : 16|1@1+", " SG_ EN : 10|1@1+", 1)  # overlaps SCMD
    bad = tmp_path / "overlap.dbc"
    bad.write_text(text)
    good["dbc"] = str(bad)
    message = load_error(tmp_path, good)
    assert "overlap.dbc" in message and "strict" in message


def test_sha256_mismatch(tmp_path: Path, good: dict, model: Path) -> None:
    good["model"]["sha256"] = "0" * 64
    message = load_error(tmp_path, good)
    assert "sha256 mismatch" in message and model.name in message


def test_missing_model_file(tmp_path: Path, good: dict) -> None:
    good["model"]["path"] = str(tmp_path / "absent.onnx")
    message = load_error(tmp_path, good)
    assert "model.path: model file not found" in message and "absent.onnx" in message


def test_model_that_is_not_onnx(tmp_path: Path, good: dict) -> None:
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not a model at all")
    good["model"]["path"] = str(junk)
    assert "junk.onnx: not a loadable ONNX model" in load_error(tmp_path, good)


def test_model_without_gateway_metadata(tmp_path: Path, good: dict) -> None:
    import onnx

    from tests.onnx_models import build_mlp_model, random_mlp_weights
    path = tmp_path / "bare.onnx"
    onnx.save(build_mlp_model(random_mlp_weights(24), None), str(path))
    good["model"]["path"] = str(path)
    assert "lacks 'dbw_gateway'" in load_error(tmp_path, good)


def test_model_width_not_matching_features_times_taps(tmp_path: Path, good: dict) -> None:
    path = make_model(tmp_path, seed=3, input_width=20)   # metadata says 8 taps x 3 features = 24
    good["model"]["path"] = str(path)
    message = load_error(tmp_path, good)
    assert "width 20" in message and "24" in message and path.name in message


def test_model_period_not_matching_compensator(tmp_path: Path, good: dict) -> None:
    good["model"]["path"] = str(make_model(tmp_path, seed=4, period_s=0.02))
    message = load_error(tmp_path, good)
    assert "compensator.period_s" in message and "0.02" in message


def test_model_feature_the_roles_cannot_provide(tmp_path: Path, good: dict) -> None:
    good["model"]["path"] = str(make_model(tmp_path, seed=5, features=("command_in", "yaw_rate")))
    del good["roles"]["yaw_rate"]
    message = load_error(tmp_path, good)
    assert "roles.yaw_rate" in message and "yaw_rate" in message


def test_duplicate_yaml_key(tmp_path: Path, good: dict) -> None:
    path = write_config(tmp_path / "gw.yaml", good)
    path.write_text(path.read_text() + "\nschema: 1\n")
    with pytest.raises(UserError, match="duplicate key 'schema'"):
        load_config(path)


def test_invalid_yaml_names_the_line(tmp_path: Path) -> None:
    path = tmp_path / "gw.yaml"
    path.write_text("schema: 1\nbuses: [unclosed\n")
    with pytest.raises(UserError, match=r"gw.yaml:\d+: not valid YAML"):
        load_config(path)


def test_missing_config_file(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="config file not found"):
        load_config(tmp_path / "none.yaml")
