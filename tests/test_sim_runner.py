"""Lockstep runs on virtual buses: determinism, the double lane change, the ECU watchdog, delay in the log."""

from __future__ import annotations

import csv
import dataclasses
import math
import threading

import numpy as np
import pytest

from dbw_gateway.learn.canlog import decode_log
from dbw_gateway.learn.carconfig import load_learn_config
from dbw_gateway.learn.delay import shift_rmse_curve, straight_curve_rmse, xcorr_delay
from dbw_gateway.sim.logs import TRAJECTORY_COLUMNS
from dbw_gateway.sim.params import EcuParams, SimParams
from dbw_gateway.sim.plant import SimSettings
from dbw_gateway.sim.runner import bridge_factory, run_lockstep
from dbw_gateway.sim.scenarios import get_scenario

from .conftest import DEFAULT_CONFIG

REPORT_PERIOD = 0.02
# A command received at t acts over the plant step [t + τ, t + τ + dt], so the first report that can
# show it is one step after τ (docs/simulator.md, "The identified delay's offset"); since the delay line
# was fixed (it was one step short) the identified delay sits at τ + dt plus the lag and backlash.
PLANT_STEP = 0.01


def log_series(path):
    """(t, u, θ) on the 50 Hz steering-report grid from a log: command held (the ECU's ZOH), angle as logged."""
    decoded = decode_log(path, load_learn_config(DEFAULT_CONFIG), roles=["command_in", "measured_angle"])
    cmd, angle = decoded.series["command_in"], decoded.series["measured_angle"]
    keep = angle.t >= cmd.t[0]
    t = angle.t[keep]
    index = np.searchsorted(cmd.t, t + 1e-9, side="right") - 1
    return t, cmd.value[index], angle.value[keep]


def test_same_seed_same_log_bytes_and_a_different_seed_differs(tmp_path):
    scenario = get_scenario("dlc")
    runs = {}
    for name, seed in (("a", 4), ("b", 4), ("c", 5)):
        for suffix in (".asc", ".log", ".blf"):
            run_lockstep(scenario, SimSettings(seed=seed, max_duration_s=6.0),
                         log_path=tmp_path / f"{name}{suffix}", log_start_s=1_797_321_600.0)
        runs[name] = {s: (tmp_path / f"{name}{s}").read_bytes() for s in (".asc", ".log", ".blf")}
    assert runs["a"] == runs["b"]
    assert runs["a"][".asc"] != runs["c"][".asc"]
    assert runs["a"][".log"] != runs["c"][".log"]
    assert len(runs["a"][".log"].splitlines()) > 1000


@pytest.fixture(scope="module")
def dlc_run(tmp_path_factory):
    """The paper's case: ISO double lane change at 30 km/h, real gateway loop in pass-through."""
    out = tmp_path_factory.mktemp("dlc")
    result = run_lockstep(get_scenario("dlc"), SimSettings(seed=1), log_path=out / "dlc.blf",
                          trajectory_path=out / "dlc.csv")
    return result, out


def test_baseline_planner_completes_the_double_lane_change(dlc_run):
    result, _ = dlc_run
    assert result.completed
    assert result.lane_violations() == []
    assert result.max_abs_lateral_error < 0.5                    # m, at the CG
    assert np.all(result.ecu_enabled[result.t > 0.3] == 1.0)
    assert np.max(np.abs(result.road_angle)) < 0.4
    # it did change lanes: the side lane is ~3.6 m to the left
    assert result.y.max() > 3.2
    assert result.frames["ecu_received"] == result.frames["planner_sent"]


def test_trajectory_csv_holds_the_ground_truth(dlc_run):
    result, out = dlc_run
    with open(out / "dlc.csv", newline="") as handle:
        rows = list(csv.reader(handle))
    assert tuple(rows[0]) == TRAJECTORY_COLUMNS
    assert len(rows) - 1 == len(result.t)
    column = TRAJECTORY_COLUMNS.index("lateral_error")
    errors = np.array([float(r[column]) for r in rows[1:]])
    np.testing.assert_allclose(errors, result.lateral_error, atol=1e-5, rtol=1e-5)
    # lateral error is recomputable from the positions against the reference path
    recomputed = result.scenario.path.lateral_errors(result.x, result.y)
    np.testing.assert_allclose(recomputed, result.lateral_error, atol=1e-9)


def test_delay_measured_from_the_log_by_cross_correlation_is_tau(dlc_run):
    _, out = dlc_run
    t, u, theta = log_series(out / "dlc.blf")
    estimate = xcorr_delay(u, theta, REPORT_PERIOD, max_delay_s=0.5)
    assert estimate.trusted
    assert abs(estimate.tau_s - (EcuParams().tau_s + PLANT_STEP)) <= REPORT_PERIOD


@pytest.mark.parametrize("tau", [0.1, 0.3])
def test_delay_measured_follows_the_configured_tau(tmp_path, tau):
    params = SimParams(ecu=dataclasses.replace(EcuParams(), tau_s=tau))
    run_lockstep(get_scenario("dlc"), SimSettings(seed=2, params=params), log_path=tmp_path / "run.log")
    t, u, theta = log_series(tmp_path / "run.log")
    estimate = xcorr_delay(u, theta, REPORT_PERIOD, max_delay_s=0.6)
    assert abs(estimate.tau_s - (tau + PLANT_STEP)) <= REPORT_PERIOD


@pytest.mark.slow
def test_rich_drive_log_shows_the_papers_delay_share_and_larger_error_on_curves(tmp_path):
    """On the training drive the delay explains ~71 % of the error (paper eq. 8: 71.3 %)."""
    result = run_lockstep(get_scenario("rich"), SimSettings(seed=0), log_path=tmp_path / "rich.blf")
    assert result.completed
    t, u, theta = log_series(tmp_path / "rich.blf")
    curve = shift_rmse_curve(t, u, theta)
    assert curve.tau_s == pytest.approx(0.2, abs=REPORT_PERIOD + 1e-9)
    assert 0.66 <= curve.share_explained <= 0.77
    split = straight_curve_rmse(u, theta)
    assert split.n_curve > 1000 and split.n_straight > 1000
    assert split.rmse_curve > 1.5 * split.rmse_straight


def _report_flags(path):
    decoded = decode_log(path, load_learn_config(DEFAULT_CONFIG), roles=["ecu_enabled"])
    return decoded.series["ecu_enabled"]


def test_ecu_disengages_when_commands_stop(tmp_path):
    settings = SimSettings(seed=0, planner_silent_after_s=3.0, max_duration_s=5.0)
    result = run_lockstep(get_scenario("dlc"), settings, log_path=tmp_path / "stop.log")
    t = result.t
    assert np.all(result.ecu_enabled[(t > 0.3) & (t < 3.0)] == 1.0)
    off = t[result.ecu_enabled == 0.0]
    t_off = off[off > 1.0][0]
    # last command at 2.95 s, the ECU's watchdog is 100 ms
    assert t_off == pytest.approx(3.05, abs=0.02)
    assert np.all(result.ecu_timeout[t > 3.1] == 1.0)
    # and the report on the bus says so
    enabled = _report_flags(tmp_path / "stop.log")
    assert np.all(enabled.value[enabled.t > 3.1] == 0.0)
    assert np.all(enabled.value[(enabled.t > 0.5) & (enabled.t < 3.0)] == 1.0)


def test_ecu_disengages_on_a_stalled_counter():
    settings = SimSettings(seed=0, counter_frozen_after_s=2.0, max_duration_s=3.0)
    result = run_lockstep(get_scenario("dlc"), settings)
    assert result.ecu_enabled[-1] == 0.0 and result.ecu_timeout[-1] == 1.0
    assert np.all(result.ecu_enabled[(result.t > 0.3) & (result.t < 2.0)] == 1.0)


def test_driver_override_is_reported_and_the_ecu_lets_go():
    scenario = get_scenario("rich", duration_s=30.0, override_at_s=10.0)
    result = run_lockstep(scenario, SimSettings(seed=0, max_duration_s=15.0))
    window = (result.t > 10.05) & (result.t < 11.5)
    assert np.all(result.ecu_override[window] == 1.0)
    assert np.all(result.ecu_enabled[window] == 0.0)
    assert np.all(result.ecu_enabled[result.t > 11.7] == 1.0)


def test_parallel_runs_do_not_cross_talk():
    scenario = get_scenario("dlc")
    settings = SimSettings(seed=3, max_duration_s=8.0)
    alone = run_lockstep(scenario, settings, gateway_factory=bridge_factory)
    results = {}

    def worker(key):
        results[key] = run_lockstep(scenario, settings, gateway_factory=bridge_factory)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(3)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    for res in results.values():
        np.testing.assert_array_equal(res.sw_angle_true, alone.sw_angle_true)
        assert res.frames == alone.frames


def test_multibody_model_runs_the_double_lane_change_and_agrees_with_single_track(dlc_run):
    single, _ = dlc_run
    result = run_lockstep(get_scenario("dlc"), SimSettings(seed=1, model="mb"), gateway_factory=bridge_factory)
    assert result.completed
    assert result.lane_violations() == []
    assert result.max_abs_lateral_error == pytest.approx(single.max_abs_lateral_error, rel=0.3)
    peak = np.max(np.abs(result.sw_angle_true))
    assert peak == pytest.approx(np.max(np.abs(single.sw_angle_true)), rel=0.1)


def test_shared_bus_config_runs_through_the_gateway(tmp_path):
    """One bus for planner and ECU: the planner sends SteeringCmdPlanner, the gateway re-emits SteeringCmd."""
    from dbw_gateway.sim.runner import settings_from_config
    from tests.support_config import config_data, write_config

    data = config_data(None)
    data["buses"]["vehicle"] = dict(data["buses"]["planner"])
    data["roles"]["command_in"] = {"message": "SteeringCmdPlanner", "signal": "SCMD"}
    config = write_config(tmp_path / "shared.yaml", data)
    settings = settings_from_config(config, seed=1)
    assert settings.shared_bus and settings.command_in[0] == "SteeringCmdPlanner"
    result = run_lockstep(get_scenario("dlc"), settings)
    assert result.completed and result.lane_violations() == []
    assert result.frames["ecu_received"] == result.frames["planner_sent"]
    np.testing.assert_allclose(result.u[result.t > 0.1], result.u2[result.t > 0.1], atol=math.radians(0.1))


def test_planner_enable_bit_clear_keeps_the_ecu_off():
    result = run_lockstep(get_scenario("dlc"), SimSettings(seed=0, planner_enable=False, max_duration_s=2.0))
    assert np.all(result.ecu_enabled == 0.0)
    assert np.all(result.sw_angle_true == pytest.approx(result.sw_angle_true[0], abs=0.2))


def test_a_car_that_leaves_the_road_stops_there_when_asked():
    # The planner's enable bit clear: the wheel stays straight and the U-turn's car drives off the path.
    scenario = get_scenario("uturn")
    kept_on = run_lockstep(scenario, SimSettings(seed=0, planner_enable=False, max_duration_s=30.0))
    stopped = run_lockstep(scenario, SimSettings(seed=0, planner_enable=False, max_duration_s=30.0,
                                                 stop_off_road_m=2.0))
    assert np.max(np.abs(kept_on.lateral_error)) > 5.0
    assert not stopped.completed and stopped.left_road and not kept_on.left_road
    assert abs(stopped.lateral_error[-1]) > 2.0 >= np.max(np.abs(stopped.lateral_error[:-1]))
    n = len(stopped.t)
    assert n < len(kept_on.t)
    np.testing.assert_array_equal(stopped.lateral_error, kept_on.lateral_error[:n])   # the same run, up to there


def test_reports_carry_the_dbc_scaling_and_rates(dlc_run):
    _, out = dlc_run
    config = load_learn_config(DEFAULT_CONFIG)
    decoded = decode_log(out / "dlc.blf", config, roles=["measured_angle", "speed", "yaw_rate", "accel_lat"])
    angle_deg = np.degrees(decoded.series["measured_angle"].value)
    np.testing.assert_allclose(angle_deg * 10, np.round(angle_deg * 10), atol=1e-6)   # 0.1 deg steps
    speed = decoded.series["speed"]
    assert np.median(np.diff(speed.t)) == pytest.approx(0.02)                          # 50 Hz
    assert np.median(speed.value) == pytest.approx(30 / 3.6, abs=0.01)
    assert np.median(np.diff(decoded.series["yaw_rate"].t)) == pytest.approx(0.01)     # 100 Hz
    assert np.median(np.diff(decoded.series["accel_lat"].t)) == pytest.approx(0.02)


def test_a_simulator_frame_copies_as_python_can_copies_a_message():
    """The virtual bus deep-copies each frame per receiver: SimFrame's copy equals can.Message's."""
    import copy

    import can

    from dbw_gateway.sim.frames import SimFrame

    fields = dict(timestamp=12.5, arbitration_id=0x1234, is_extended_id=True, channel="dbw-vehicle", dlc=8,
                  data=bytearray(b"\x01\x02\x03\x04\xfe\xff\x00\x80"), is_rx=False, is_fd=False)
    frame, message = SimFrame(**fields), can.Message(**fields)
    ours, theirs = copy.deepcopy(frame), copy.deepcopy(message)
    assert type(ours) is SimFrame
    assert ours.equals(theirs, timestamp_delta=None, check_channel=True, check_direction=True)
    assert ours.timestamp == theirs.timestamp and ours.dlc == theirs.dlc
    assert ours.data == frame.data and ours.data is not frame.data   # its own payload
    ours.data[0] = 0xAA
    assert frame.data[0] == 0x01
    bus_a = can.Bus(interface="virtual", channel="simframe-copy")
    bus_b = can.Bus(interface="virtual", channel="simframe-copy")
    try:
        bus_a.send(frame)
        got = bus_b.recv(timeout=1.0)
        assert type(got) is SimFrame and got.is_rx and got.data == frame.data and got.data is not frame.data
    finally:
        bus_a.shutdown()
        bus_b.shutdown()


def test_a_simulator_data_frame_is_the_frame_the_keyword_constructor_builds():
    import can

    from dbw_gateway.sim.frames import SimFrame

    fast = SimFrame.data_frame(0x65, False, b"\x01\x02\x03", 4.25)
    slow = SimFrame(timestamp=4.25, arbitration_id=0x65, is_extended_id=False, data=b"\x01\x02\x03")
    assert type(fast) is SimFrame
    for name in can.Message.__slots__:
        if name != "__weakref__":
            assert getattr(fast, name) == getattr(slow, name), name
    assert isinstance(fast.data, bytearray)


def test_the_lockstep_bus_reads_and_sends_as_the_virtual_bus_does():
    """LockstepBus: an empty non-blocking read is None at once, a waiting read still waits for a frame
    from another thread, a closed bus raises, and a plain can.Message arrives as a SimFrame with its
    fields (python-can's per-receiver copy: its own payload, rx side, the channel's name)."""
    import can

    from dbw_gateway.sim.bus import LockstepBus
    from dbw_gateway.sim.frames import SimFrame

    a, b = LockstepBus(channel="lockstep-bus-test"), LockstepBus(channel="lockstep-bus-test")
    try:
        assert b.recv(0.0) is None
        sent = can.Message(arbitration_id=0x1F0, is_extended_id=False, data=b"\xaa\xbb", is_rx=False)
        a.send(sent)
        assert a.recv(0.0) is None                       # never reads back its own frame
        got = b.recv(0.0)
        assert type(got) is SimFrame and got.is_rx and got.channel == "lockstep-bus-test"
        assert got.equals(sent, timestamp_delta=None, check_direction=False, check_channel=False)
        assert got.data is not sent.data and b.recv(0.0) is None
        later = threading.Timer(0.05, a.send, args=(SimFrame.data_frame(0x2, False, b"\x01", 0.0),))
        later.start()
        waited = b.recv(2.0)
        later.join()
        assert waited is not None and waited.arbitration_id == 0x2
    finally:
        a.shutdown()
        b.shutdown()
    with pytest.raises(can.CanOperationError):
        b.recv(0.0)


def test_lockstep_without_forwarding_drives_the_same_to_the_bit():
    """lockstep_gateway turns user-space forwarding off (nothing simulated reads a forwarded frame):
    the compensated run, its cycle records and the ECU's frames are those of the forwarding loop."""
    from dbw_gateway.adaptation import AdaptationSettings
    from dbw_gateway.config import load_config
    from dbw_gateway.evaluate.runner import RecordCollector
    from dbw_gateway.loop import build_gateway
    from dbw_gateway.sim.params import PlannerParams
    from dbw_gateway.sim.runner import lockstep_gateway

    config = dataclasses.replace(load_config(DEFAULT_CONFIG), adaptation=AdaptationSettings(enabled=False))
    assert config.bridge.forward and config.model is not None
    params = SimParams(planner=PlannerParams(publish_lateral_error=True))    # PlannerStatus frames too
    runs = {}
    for forward in (True, False):
        collector = RecordCollector()

        def factory(planner_bus, vehicle_bus, clock, forward=forward, collector=collector):
            if forward:
                return build_gateway(config, planner_bus, vehicle_bus, clock=clock, telemetry=collector)
            return lockstep_gateway(config, planner_bus, vehicle_bus, clock, telemetry=collector)

        result = run_lockstep(get_scenario("dlc"), SimSettings(seed=2, params=params, max_duration_s=12.0),
                              gateway_factory=factory)
        runs[forward] = (result, [{k: v for k, v in r.items() if k != "latency_s"} for r in collector.records])
    (on, on_records), (off, off_records) = runs[True], runs[False]
    assert on.frames["planner_received"] > 1000 and off.frames["planner_received"] == 0
    assert on.frames["ecu_received"] == off.frames["ecu_received"] == on.frames["planner_sent"] // 2  # + status
    assert sum(r["u1"] != 0.0 for r in on_records) > 100            # the correction ran
    assert on_records == off_records
    for name in ("x", "y", "yaw", "u", "sw_angle_true", "lateral_error"):
        assert np.array_equal(getattr(on, name), getattr(off, name)), name


def test_lockstep_config_turns_only_forwarding_off():
    from dbw_gateway.config import load_config
    from dbw_gateway.evaluate import warmup
    from dbw_gateway.sim.runner import lockstep_config

    config = load_config(DEFAULT_CONFIG, validate_model=False)
    off = lockstep_config(config)
    assert config.bridge.forward and not off.bridge.forward
    assert dataclasses.replace(off, bridge=config.bridge) == config
    assert lockstep_config(off) is off
    assert warmup._build_wiring(config).forward is False      # the warm-up's shared loop as well


@pytest.mark.parametrize("periods_s", [(0.02, 0.02, 0.02, 0.01), (0.02, 0.05, 0.03, 0.01), (97.01, 89.99, 0.01, 0.02)])
def test_the_report_schedule_lists_what_is_due_at_every_step(periods_s):
    """Listed once per report cycle, or worked out per step when the cycle is long: the same reports."""
    from dbw_gateway.sim.params import SensorParams
    from dbw_gateway.sim.sensors import MAX_LISTED_CYCLE, ReportSchedule

    names = ("steering_period_s", "wheel_period_s", "accel_period_s", "gyro_period_s")
    schedule = ReportSchedule(dataclasses.replace(SensorParams(), **dict(zip(names, periods_s, strict=True))), 0.01)
    every = dict(zip(("SteeringReport", "WheelSpeedReport", "AccelReport", "GyroReport"),
                     (round(p / 0.01) for p in periods_s), strict=True))
    assert bool(schedule._due) == (math.lcm(*every.values()) <= MAX_LISTED_CYCLE)
    for step in [*range(0, 400), 9701, 8999, 9701 * 8999]:
        assert list(schedule.due(step)) == [name for name, n in every.items() if step % n == 0], step
