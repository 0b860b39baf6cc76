"""Integration: a scripted planner and ECU on python-can's virtual bus around the real GatewayLoop.

Every assertion is about frames on the wire (decoded with cantools) or the loop's counters and
telemetry records. The model is a real ONNX graph, ê(t+τ) = error_in(t) = u2 − θ (tests/onnx_models),
with ki = kd = 0 so the compensated command is u2 + kp·(u2 − θ), computable by hand.
"""

from __future__ import annotations

import math
import threading
import time
import uuid
from pathlib import Path

import can
import pytest

from dbw_gateway.config import load_config
from dbw_gateway.loop import GatewayLoop, build_gateway, build_wiring
from tests.onnx_models import linear_model, make_metadata
from tests.support_config import config_data, error_model, write_config

KP = 0.4
TAPS = 4  # error_model: 4 taps → 3 warm-up cycles in pass-through

REPORT_DEFAULTS = {"CMD": 0.0, "TMODE": 0, "TORQUE": 0.5, "ENABLED": 1, "OVERRIDE": 0, "FLTPWR": 0,
                   "FLTWDC": 0, "FLTBUS1": 0, "FLTBUS2": 0, "FLTCAL": 0, "TMOUT": 0}
COMMAND_DEFAULTS = {"EN": 1, "CLEAR": 0, "IGNORE": 1, "QUIET": 1, "CMD_TYPE": 0, "SVEL": 100}


class Recorder:
    """A telemetry sink that keeps the records and checks the core lock is not held while publishing."""

    def __init__(self) -> None:
        self.records: list[dict] = []
        self.loop: GatewayLoop | None = None
        self.published_under_lock = 0

    def publish_cycle(self, record: dict) -> None:
        if self.loop is not None and self.loop._lock.locked():
            self.published_under_lock += 1
        self.records.append(dict(record))

    def close(self) -> None:
        pass


class Rig:
    """Planner and ECU buses (the scripted sides) plus the gateway's own bus objects."""

    def __init__(self, tmp_path: Path, *, model: str | Path | None = "error", shared: bool = False,
                 mutate=None) -> None:
        tag = uuid.uuid4().hex[:8]
        planner_ch, vehicle_ch = f"p-{tag}", (f"p-{tag}" if shared else f"v-{tag}")
        self.planner_channel = planner_ch
        if model == "error":
            model = error_model(tmp_path)
        data = config_data(model, planner_channel=planner_ch, vehicle_channel=vehicle_ch)
        data["compensator"].update(kp=KP, ki=0.0, kd=0.0)
        if shared:
            data["roles"]["command_in"] = {"message": "SteeringCmdPlanner", "signal": "SCMD"}
        if mutate:
            mutate(data)
        self.config = load_config(write_config(tmp_path / f"gw-{tag}.yaml", data))
        self.db = self.config.database
        self.cmd_in = self.db.get_message_by_name(self.config.roles["command_in"].message)
        self.cmd_out = self.db.get_message_by_name("SteeringCmd")
        self.report = self.db.get_message_by_name("SteeringReport")
        self.gw_planner = can.Bus(interface="virtual", channel=planner_ch)
        self.gw_vehicle = self.gw_planner if shared else can.Bus(interface="virtual", channel=vehicle_ch)
        self.planner = can.Bus(interface="virtual", channel=planner_ch)
        self.ecu = can.Bus(interface="virtual", channel=vehicle_ch)
        self.now = 0.0
        self.telemetry = Recorder()
        self.loop = build_gateway(self.config, self.gw_planner, self.gw_vehicle, clock=lambda: self.now,
                                  telemetry=self.telemetry)
        self.telemetry.loop = self.loop
        self.count = 0

    def close(self) -> None:
        self.loop.close()
        buses = {id(b): b for b in (self.gw_planner, self.gw_vehicle, self.planner, self.ecu)}
        for bus in buses.values():
            bus.shutdown()

    # scripted sides ----------------------------------------------------------------------------
    def report_frame(self, angle_deg: float, speed_kph: float = 36.0, **signals) -> can.Message:
        values = {**REPORT_DEFAULTS, "ANGLE": angle_deg, "SPEED": speed_kph, **signals}
        return can.Message(arbitration_id=self.report.frame_id, is_extended_id=False,
                           data=self.report.encode(values))

    def command_frame(self, u2_deg: float, **signals) -> can.Message:
        values = {**COMMAND_DEFAULTS, "SCMD": u2_deg, "COUNT": self.count % 256, **signals}
        self.count += 1
        return can.Message(arbitration_id=self.cmd_in.frame_id, is_extended_id=False,
                           data=self.cmd_in.encode(values))

    def cycle(self, u2_deg: float = 10.0, angle_deg: float | None = 5.0, *, report: dict | None = None,
              command: dict | None = None, send_command: bool = True, dt: float = 0.05):
        """One 50 ms cycle: ECU report, planner command, poll. Returns (sent command, frames at ECU)."""
        self.now += dt
        if angle_deg is not None:
            self.ecu.send(self.report_frame(angle_deg, **(report or {})))
        sent = None
        if send_command:
            sent = self.command_frame(u2_deg, **(command or {}))
            self.planner.send(sent)
        self.loop.poll()
        return sent, drain(self.ecu)

    def warm_up(self, n: int = TAPS + 2) -> None:
        for _ in range(n):
            self.cycle()


def drain(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (msg := bus.recv(0.0)) is not None:
        out.append(msg)
    return out


def commands_at(frames: list[can.Message], frame_id: int = 0x064) -> list[can.Message]:
    return [m for m in frames if m.arbitration_id == frame_id]


@pytest.fixture()
def rig(tmp_path: Path):
    r = Rig(tmp_path)
    yield r
    r.close()


# --------------------------------------------------------------------------------- command path


def test_compensated_command_keeps_the_planners_bits(rig: Rig) -> None:
    rig.warm_up()
    for count_signals in ({"QUIET": 1, "SVEL": 100}, {"QUIET": 0, "SVEL": 250, "CLEAR": 1, "IGNORE": 0}):
        sent, at_ecu = rig.cycle(10.0, 5.0, command=count_signals)
        (out,) = commands_at(at_ecu)
        decoded = rig.cmd_out.decode(out.data)
        planner = rig.cmd_in.decode(sent.data)
        # u = u2 + kp·(u2 − θ) = 10 + 0.4·5 = 12 deg
        assert decoded["SCMD"] == pytest.approx(12.0, abs=0.05)
        for name in ("EN", "CLEAR", "IGNORE", "QUIET", "CMD_TYPE", "SVEL", "COUNT"):
            assert decoded[name] == planner[name], name
        assert not out.is_extended_id and len(out.data) == 8
    assert rig.telemetry.records[-1]["mode"] in ("PI", "PD") and rig.telemetry.records[-1]["reason"] == ""


def test_rolling_counter_passes_through_every_value(rig: Rig) -> None:
    rig.count = 250
    seen = []
    for _ in range(12):
        _, at_ecu = rig.cycle()
        seen += [rig.cmd_out.decode(m.data)["COUNT"] for m in commands_at(at_ecu)]
    assert seen == [(250 + i) % 256 for i in range(12)]


def test_warm_up_is_an_exact_passthrough(rig: Rig) -> None:
    for _ in range(TAPS - 1):
        sent, at_ecu = rig.cycle(10.0, 5.0)
        (out,) = commands_at(at_ecu)
        assert bytes(out.data) == bytes(sent.data)
    assert [r["reason"] for r in rig.telemetry.records] == ["warming_up"] * (TAPS - 1)
    _, at_ecu = rig.cycle(10.0, 5.0)
    assert rig.cmd_out.decode(commands_at(at_ecu)[0].data)["SCMD"] == pytest.approx(12.0, abs=0.05)


@pytest.mark.parametrize(("label", "report", "command", "reason"), [
    ("driver override", {"OVERRIDE": 1}, None, "override"),
    ("ECU disengaged", {"ENABLED": 0}, None, "ecu_disengaged"),
    ("planner EN clear", None, {"EN": 0}, "not_enabled"),
])
def test_passthrough_is_byte_identical(rig: Rig, label: str, report, command, reason: str) -> None:
    rig.warm_up()
    for _ in range(3):
        sent, at_ecu = rig.cycle(10.0, 5.0, report=report, command=command)
        (out,) = commands_at(at_ecu)
        assert bytes(out.data) == bytes(sent.data), label
        assert rig.telemetry.records[-1]["reason"] == reason
        assert rig.telemetry.records[-1]["mode"] == "passthrough"
    # and compensation comes back (ramping in) once the condition clears
    for _ in range(TAPS + 2):
        _, at_ecu = rig.cycle(10.0, 5.0)
    assert rig.cmd_out.decode(commands_at(at_ecu)[0].data)["SCMD"] == pytest.approx(12.0, abs=0.05)


def test_stale_reports_mean_passthrough(rig: Rig) -> None:
    rig.warm_up()
    rig.cycle(10.0, 5.0)
    for _ in range(4):  # commands keep coming, reports stopped: 0.2 s > staleness 0.1 s
        sent, at_ecu = rig.cycle(10.0, None)
    (out,) = commands_at(at_ecu)
    assert bytes(out.data) == bytes(sent.data)
    assert rig.telemetry.records[-1]["reason"] == "stale_reports"
    assert rig.loop.counters["core"]["stale_reports"] >= 1


def test_model_failure_means_passthrough(tmp_path: Path) -> None:
    meta = make_metadata(features=("error_in", "speed"), taps=TAPS, input_min=(-10, -1), input_max=(10, 60))
    nan_model = linear_model(tmp_path / "nan.onnx", meta, [0.0] * meta.input_width, bias=math.nan)
    rig = Rig(tmp_path, model=nan_model)
    try:
        rig.warm_up()
        sent, at_ecu = rig.cycle(10.0, 5.0)
        (out,) = commands_at(at_ecu)
        assert bytes(out.data) == bytes(sent.data)
        assert rig.telemetry.records[-1]["reason"] == "non_finite"
        assert rig.telemetry.records[-1]["e_hat"] is None
    finally:
        rig.close()


def test_no_model_configured_is_a_passthrough_gateway(tmp_path: Path) -> None:
    rig = Rig(tmp_path, model=None)
    try:
        for _ in range(5):
            sent, at_ecu = rig.cycle(10.0, 5.0)
            assert [bytes(m.data) for m in commands_at(at_ecu)] == [bytes(sent.data)]
        assert rig.loop.counters["core"]["no_model"] == 5 and rig.loop.status()["model_id"] is None
    finally:
        rig.close()


def test_nothing_is_sent_when_the_planner_stops(rig: Rig) -> None:
    rig.warm_up()
    before = rig.loop.counters["frames_out"]
    for _ in range(10):  # reports keep flowing, no commands
        _, at_ecu = rig.cycle(send_command=False)
        assert commands_at(at_ecu) == []
    assert rig.loop.counters["frames_out"] == before


def test_bad_command_frame_is_counted_and_sends_nothing(rig: Rig) -> None:
    rig.warm_up()
    rig.now += 0.05
    rig.planner.send(can.Message(arbitration_id=0x064, is_extended_id=False, data=b"\x01\x02\x03"))
    rig.loop.poll()
    assert commands_at(drain(rig.ecu)) == []
    counters = rig.loop.counters
    assert counters["frames_bad"] == 1 and counters["bad_reasons"] == {"dlc": 1}
    assert counters["commands_dropped"] == 1
    _, at_ecu = rig.cycle()   # and the next good command goes through
    assert len(commands_at(at_ecu)) == 1


def test_bad_report_is_counted_forwarded_and_not_fatal(rig: Rig) -> None:
    rig.warm_up()
    drain(rig.planner)
    rig.ecu.send(can.Message(arbitration_id=0x065, is_extended_id=False, data=b"\x00\x01"))
    rig.loop.poll()
    assert rig.loop.counters["bad_reasons"] == {"dlc": 1}
    assert [bytes(m.data) for m in drain(rig.planner)] == [b"\x00\x01"]  # the bridge is transparent
    _, at_ecu = rig.cycle()
    assert len(commands_at(at_ecu)) == 1


# --------------------------------------------------------------------------------------- bridge


def test_bridge_forwards_every_other_frame_both_ways_unchanged(rig: Rig) -> None:
    from_planner = [can.Message(arbitration_id=0x300, is_extended_id=False, data=b"\xde\xad\xbe\xef"),
                    can.Message(arbitration_id=0x18FF0064, is_extended_id=True, data=bytes(range(8))),
                    can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b"")]
    from_ecu = [rig.report_frame(3.0),
                can.Message(arbitration_id=0x06C, is_extended_id=False, data=bytes(8)),
                can.Message(arbitration_id=0x200, is_extended_id=False, data=b"\x11\x22")]
    for msg in from_planner:
        rig.planner.send(msg)
    for msg in from_ecu:
        rig.ecu.send(msg)
    rig.loop.poll()
    key = lambda m: (m.arbitration_id, m.is_extended_id, bytes(m.data))  # noqa: E731
    assert [key(m) for m in drain(rig.ecu)] == [key(m) for m in from_planner]
    assert [key(m) for m in drain(rig.planner)] == [key(m) for m in from_ecu]
    assert rig.loop.counters["frames_forwarded"] == 6


def test_command_ids_are_never_forwarded(rig: Rig) -> None:
    rig.warm_up()
    drain(rig.planner)
    # someone else's 0x064 on the vehicle side must not reach the planner as if it were its own
    rig.ecu.send(can.Message(arbitration_id=0x064, is_extended_id=False, data=bytes(8)))
    rig.loop.poll()
    assert commands_at(drain(rig.planner)) == []
    # the planner's command reaches the ECU once (compensated), never also as a forwarded copy
    _, at_ecu = rig.cycle()
    assert len(commands_at(at_ecu)) == 1


def test_bridge_off_forwards_nothing(tmp_path: Path) -> None:
    rig = Rig(tmp_path, mutate=lambda d: d["bridge"].update(forward=False))
    try:
        rig.planner.send(can.Message(arbitration_id=0x300, data=b"\x01"))
        rig.ecu.send(rig.report_frame(1.0))
        rig.loop.poll()
        assert drain(rig.ecu) == [] and drain(rig.planner) == []
        _, at_ecu = rig.cycle()
        assert len(commands_at(at_ecu)) == 1   # the command path still works
    finally:
        rig.close()


def test_reports_feed_the_core_and_the_record(rig: Rig) -> None:
    rig.warm_up()
    rig.cycle(10.0, -7.5, report={"SPEED": 72.0, "TORQUE": 1.25})
    record = rig.telemetry.records[-1]
    assert record["angle"] == pytest.approx(math.radians(-7.5), abs=1e-6)
    assert record["speed"] == pytest.approx(20.0, abs=1e-6)
    assert record["torque"] == pytest.approx(1.25)


# ----------------------------------------------------------------------------------- shared bus


def test_one_shared_bus(tmp_path: Path) -> None:
    rig = Rig(tmp_path, shared=True)
    try:
        rig.planner.send(can.Message(arbitration_id=0x300, data=b"\x01"))
        rig.warm_up()
        sent, seen = rig.cycle(10.0, 5.0)
        # the ECU (on the same bus) sees the planner's 0x164, the gateway's 0x064, nothing forwarded
        outs = commands_at(seen, 0x064)
        assert len(outs) == 1
        assert rig.cmd_out.decode(outs[0].data)["SCMD"] == pytest.approx(12.0, abs=0.05)
        assert rig.cmd_out.decode(outs[0].data)["COUNT"] == rig.cmd_in.decode(sent.data)["COUNT"]
        assert len(commands_at(seen, 0x164)) == 1
        assert rig.loop.counters["frames_forwarded"] == 0
        # the gateway's own 0x064 is not received back (no echo loop): one output per command
        assert rig.loop.counters["frames_out"] == rig.loop.counters["core"]["cycles"]
    finally:
        rig.close()


# ------------------------------------------------------------------------------ telemetry, errors


def test_telemetry_is_published_outside_the_lock_with_latency(rig: Rig) -> None:
    rig.warm_up()
    assert rig.telemetry.published_under_lock == 0
    assert len(rig.telemetry.records) == TAPS + 2
    assert all(r["latency_s"] > 0 for r in rig.telemetry.records)
    status = rig.loop.status()
    assert status["frames_out"] == TAPS + 2 and status["latency_max_s"] > 0
    assert status["passthrough"]["warming_up"] == TAPS - 1


def test_send_errors_are_counted_not_fatal(rig: Rig) -> None:
    rig.warm_up()
    rig.gw_vehicle.shutdown()   # the vehicle side goes away
    rig.cycle()
    counters = rig.loop.counters
    assert counters["send_errors"] == 1 and counters["commands_dropped"] == 1


def test_swap_wiring_changes_behaviour_atomically(rig: Rig, tmp_path: Path) -> None:
    import dataclasses
    rig.warm_up()
    new = dataclasses.replace(rig.config, compensator=dataclasses.replace(rig.config.compensator, kp=0.2))
    rig.loop.swap(build_wiring(new))
    values = []
    for _ in range(TAPS + 2):
        _, at_ecu = rig.cycle(10.0, 5.0)
        values.append(rig.cmd_out.decode(commands_at(at_ecu)[0].data)["SCMD"])
    assert values[0] == pytest.approx(10.0)           # a fresh core warms up in pass-through
    assert values[-1] == pytest.approx(11.0, abs=0.05)  # 10 + 0.2 · 5


# ------------------------------------------------------------------------------------- threads


def test_threads_run_the_same_rules(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    rig.loop.clock = time.monotonic
    received: list[can.Message] = []
    done = threading.Event()

    def ecu_reader() -> None:
        while not done.is_set():
            msg = rig.ecu.recv(0.05)
            if msg is not None:
                received.append(msg)

    reader = threading.Thread(target=ecu_reader)
    reader.start()
    try:
        rig.loop.start()
        assert rig.loop.alive()
        n = 30
        for _ in range(n):
            rig.ecu.send(rig.report_frame(5.0))
            rig.planner.send(rig.command_frame(10.0))
            time.sleep(0.01)
        deadline = time.monotonic() + 5.0
        while len(commands_at(received)) < n and time.monotonic() < deadline:
            time.sleep(0.01)
        outs = commands_at(received)
        assert len(outs) == n
        assert [rig.cmd_out.decode(m.data)["COUNT"] for m in outs] == list(range(n))
        # the planner stops: nothing more comes out
        time.sleep(0.3)
        assert len(commands_at(received)) == n
    finally:
        rig.loop.stop()
        done.set()
        reader.join()
        rig.close()
    assert not rig.loop.alive()
    assert rig.loop.counters["frames_out"] == n and rig.telemetry.published_under_lock == 0


def test_a_dead_bus_ends_its_receive_thread(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    try:
        rig.loop.start()
        assert rig.loop.alive()
        rig.gw_planner.shutdown()   # recv now raises on every call
        deadline = time.monotonic() + 10.0
        while rig.loop.alive() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not rig.loop.alive()
        assert rig.loop.counters["rx_errors"] >= 1
    finally:
        rig.loop.stop()
        rig.close()


def test_loop_from_the_example_config_opens_its_own_buses(tmp_path: Path) -> None:
    data = config_data(error_model(tmp_path), planner_channel=f"p-{uuid.uuid4().hex[:6]}",
                       vehicle_channel=f"v-{uuid.uuid4().hex[:6]}")
    loop = build_gateway(load_config(write_config(tmp_path / "gw.yaml", data)))
    try:
        assert loop.owns_buses and loop.planner_bus is not loop.vehicle_bus
        assert loop.poll() == 0
    finally:
        loop.close()


def test_threads_drop_a_command_that_waited_too_long(tmp_path: Path) -> None:
    rig = Rig(tmp_path)
    rig.loop.clock = time.monotonic
    stamped = can.Bus(interface="virtual", channel=rig.planner_channel, preserve_timestamps=True)
    try:
        rig.loop.start()
        fresh = rig.command_frame(10.0)
        fresh.timestamp = time.time()
        stamped.send(fresh)                       # first command: wall-clock stamps detected
        wait_until_counter(rig.loop, "frames_out", 1)
        old = rig.command_frame(10.0)
        old.timestamp = time.time() - 0.5         # sat in a queue for 0.5 s > staleness 0.1 s
        stamped.send(old)
        wait_until_counter(rig.loop, "commands_dropped", 1)
        assert rig.loop.counters["bad_reasons"] == {"stale_command": 1}
        assert len(commands_at(drain(rig.ecu))) == 1   # only the fresh one reached the ECU
    finally:
        rig.loop.stop()
        stamped.shutdown()
        rig.close()


def wait_until_counter(loop: GatewayLoop, name: str, value: int, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while loop.counters[name] < value:
        assert time.monotonic() < deadline, f"{name} never reached {value}: {loop.counters}"
        time.sleep(0.01)


def test_roles_carried_by_the_command_frame_reach_the_core(tmp_path: Path) -> None:
    """A planner that sends its desired yaw rate inside its command frame (a DBC of our own here)."""
    from tests.support_config import DBC
    text = DBC.read_text().replace(
        ' SG_ COUNT : 56|8@1+ (1,0) [0|255] "" EPS\n',
        ' SG_ COUNT : 56|8@1+ (1,0) [0|255] "" EPS\n SG_ DYAW : 32|16@1- (0.0002,0) [-6.5536|6.5534] "rad/s" EPS\n', 1)
    dbc = tmp_path / "with_dyaw.dbc"
    dbc.write_text(text)

    def mutate(data: dict) -> None:
        data["dbc"] = str(dbc)
        data["roles"]["desired_yaw_rate"] = {"message": "SteeringCmd", "signal": "DYAW"}

    rig = Rig(tmp_path, mutate=mutate)
    try:
        for _ in range(TAPS + 2):
            rig.cycle(10.0, 5.0, command={"DYAW": 0.0})
        record = rig.telemetry.records[-1]
        # the kinematic estimate would be v·tan(u2/ratio)/L ≈ 0.041 rad/s > w0 (PD); the planner says 0
        assert record["yaw_rate_desired"] == 0.0 and record["mode"] == "PI" and record["reason"] == ""
        rig.cycle(10.0, 5.0, command={"DYAW": 0.1})
        record = rig.telemetry.records[-1]
        assert record["yaw_rate_desired"] == pytest.approx(0.1, abs=2e-4) and record["mode"] == "PD"
    finally:
        rig.close()


def test_lockstep_runs_are_deterministic(tmp_path: Path) -> None:
    """Same script, same simulated clock → the same frames and the same records, bit for bit."""
    def run(sub: str) -> tuple[list[bytes], list[dict]]:
        (tmp_path / sub).mkdir()
        rig = Rig(tmp_path / sub)
        try:
            out = []
            for k in range(40):
                u2 = 10.0 * math.sin(k / 6.0)
                angle = 10.0 * math.sin((k - 4) / 6.0)
                _, at_ecu = rig.cycle(round(u2, 1), round(angle, 1),
                                      report={"OVERRIDE": int(20 <= k < 23)})
                out += [bytes(m.data) for m in commands_at(at_ecu)]
            records = [{k: v for k, v in r.items() if k != "latency_s"} for r in rig.telemetry.records]
            return out, records
        finally:
            rig.close()

    first, second = run("a"), run("b")
    assert len(first[0]) == 40 and first == second
    assert {r["reason"] for r in first[1]} >= {"", "warming_up", "override"}


def test_shadow_mode_sends_the_planners_frame_unchanged_and_publishes_u1_shadow(tmp_path: Path) -> None:
    rig = Rig(tmp_path, mutate=lambda d: d["compensator"].update(mode="shadow"))
    try:
        rig.warm_up()
        for _ in range(5):
            sent, at_ecu = rig.cycle(10.0, 5.0)
            (out,) = commands_at(at_ecu)
            assert bytes(out.data) == bytes(sent.data)        # u2 exactly, every bit
            record = rig.telemetry.records[-1]
            assert record["reason"] == "shadow" and record["u1"] == 0.0
            # what it would have sent: kp·(u2 − θ) = 0.4·5° (the residual sees nothing applied)
            assert math.degrees(record["u1_shadow"]) == pytest.approx(2.0, abs=0.05)
        status = rig.loop.status()
        assert status["config"]["compensator_mode"] == "shadow" and status["passthrough"]["shadow"] == 8   # 3 of the warm-up + 5
        assert set(status["online"]) >= {"delay_s", "delay_confidence", "cc", "ce", "reason"}
        assert rig.loop.core.online.refreshes >= 1           # lockstep: refreshed in line by poll()
    finally:
        rig.close()


def test_poll_only_one_bus_leaves_the_other_for_later(rig) -> None:
    """Lockstep callers may drain just the bus they sent to; the other bus's frames wait, unlost."""
    rig.now = 1.0
    rig.ecu.send(rig.report_frame(5.0))
    rig.planner.send(rig.command_frame(10.0))
    assert rig.loop.poll(0.0, "vehicle") == 1            # the report (forwarded to the planner side)
    assert commands_at(drain(rig.ecu)) == []              # the command still waits on the planner bus
    assert [m.arbitration_id for m in drain(rig.planner)] == [rig.report.frame_id]
    assert rig.loop.poll(0.0, "planner") == 1
    assert len(commands_at(drain(rig.ecu))) == 1
    with pytest.raises(ValueError, match="only must be"):
        rig.loop.poll(0.0, "both")
