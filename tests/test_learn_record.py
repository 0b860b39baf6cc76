"""`dbw-gateway record`: frames of both buses land in the log with their channel, and drops are counted."""

from __future__ import annotations

import socket
import subprocess
import sys
import time
import uuid

import can
import cantools
import pytest
import yaml

from dbw_gateway.learn.record import BusRecorder
from tests.conftest import vcan0_problem
from tests.support_daemon import can_remote_command

from .conftest import DBC_PATH, DEFAULT_CONFIG, REPO

DB = cantools.database.load_file(str(DBC_PATH))
CMD = DB.get_message_by_name("SteeringCmd")
REPORT = DB.get_message_by_name("SteeringReport")


def _command(count: int, t: float) -> can.Message:
    data = CMD.encode({"SCMD": 12.5, "EN": 1, "CLEAR": 0, "IGNORE": 0, "QUIET": 0, "CMD_TYPE": 0, "SVEL": 0,
                       "COUNT": count % 256})
    return can.Message(timestamp=t, arbitration_id=CMD.frame_id, is_extended_id=False, data=data)


def _report(t: float) -> can.Message:
    data = REPORT.encode({"ANGLE": 3.0, "CMD": 12.5, "TMODE": 0, "SPEED": 30.0, "TORQUE": 0.5, "ENABLED": 1,
                          "OVERRIDE": 0, "FLTPWR": 0, "FLTWDC": 0, "FLTBUS1": 0, "FLTBUS2": 0, "FLTCAL": 0,
                          "TMOUT": 0})
    return can.Message(timestamp=t, arbitration_id=REPORT.frame_id, is_extended_id=False, data=data)


def _wait_for(predicate, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached")
        time.sleep(0.01)


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
def test_recorder_logs_both_buses_and_counts_gaps(tmp_path, suffix):
    tag = uuid.uuid4().hex[:8]
    planner = can.Bus(interface="virtual", channel=f"p-{tag}")
    vehicle = can.Bus(interface="virtual", channel=f"v-{tag}")
    # senders keep their own time stamps so the rate check sees the intended gaps
    planner_tx = can.Bus(interface="virtual", channel=f"p-{tag}", preserve_timestamps=True)
    vehicle_tx = can.Bus(interface="virtual", channel=f"v-{tag}", preserve_timestamps=True)
    path = tmp_path / f"rec{suffix}"
    recorder = BusRecorder({0: vehicle, 1: planner}, path, DB, command_channel=1, command_message="SteeringCmd")
    try:
        sent_commands = [k for k in range(60) if k not in (20, 21, 22)]   # 3 commands lost upstream
        for k in sent_commands:
            planner_tx.send(_command(k, 100.0 + 0.05 * k))
        sent_reports = [k for k in range(150) if not 80 <= k < 90]         # 10 reports missing
        for k in sent_reports:
            vehicle_tx.send(_report(100.0 + 0.02 * k))
        total = len(sent_commands) + len(sent_reports)
        _wait_for(lambda: sum(s.frames for s in recorder.channels.values()) == total)
    finally:
        recorder.stop()
        for bus in (planner, vehicle, planner_tx, vehicle_tx):
            bus.shutdown()
    summary = recorder.summary()
    drops = summary["drops"]
    assert drops["counter_gaps"] == 1 and drops["counter_missing"] == 3
    assert drops["rate_gaps"] == {"SteeringCmd": 1, "SteeringReport": 1}
    assert drops["rate_missing"] == {"SteeringCmd": 3, "SteeringReport": 10}
    assert not summary["lossless"]
    logged = list(can.LogReader(str(path)))
    by_channel = {}
    for message in logged:
        channel = message.channel if isinstance(message.channel, int) else int(str(message.channel)[-1])
        by_channel.setdefault(channel, []).append(message.arbitration_id)
    assert by_channel[1] == [CMD.frame_id] * len(sent_commands)
    assert by_channel[0] == [REPORT.frame_id] * len(sent_reports)


def test_clean_stream_is_lossless(tmp_path):
    tag = uuid.uuid4().hex[:8]
    bus = can.Bus(interface="virtual", channel=f"s-{tag}")
    tx = can.Bus(interface="virtual", channel=f"s-{tag}", preserve_timestamps=True)
    recorder = BusRecorder({0: bus}, tmp_path / "r.blf", DB, command_channel=0, command_message="SteeringCmd",
                           max_frames=300)
    try:
        for k in range(300):   # 255 -> 0 wraps the counter without a gap
            tx.send(_command(k, 5.0 + 0.05 * k))
        recorder.wait(10.0)
    finally:
        recorder.stop()
        bus.shutdown()
        tx.shutdown()
    summary = recorder.summary()
    assert summary["frames"] == 300
    assert summary["lossless"], summary["drops"]


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.mark.slow
def test_cli_records_a_remote_bus_across_processes(tmp_path):
    """The real command in its own process on python-can-remote (loopback), ended by --max-frames."""
    port = _free_port()
    server = subprocess.Popen(can_remote_command(f"rec-{port}", port), stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    config = yaml.safe_load(DEFAULT_CONFIG.read_text())
    remote = {"interface": "remote", "channel": f"ws://127.0.0.1:{port}/"}
    config["buses"] = {"planner": remote, "vehicle": remote}
    config["roles"]["command_in"] = {"message": "SteeringCmdPlanner", "signal": "SCMD"}
    config["dbc"] = str(DBC_PATH)
    config["model"] = {"path": str(tmp_path / "none.onnx"), "sha256": None}
    config_path = tmp_path / "remote.yaml"
    config_path.write_text(yaml.safe_dump(config))
    recorder = None
    try:
        sender = None
        deadline = time.monotonic() + 10
        while sender is None:
            try:
                sender = can.Bus(interface="remote", channel=f"ws://127.0.0.1:{port}/")
            except Exception:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        log = tmp_path / "remote.log"
        recorder = subprocess.Popen([sys.executable, "-m", "dbw_gateway.cli", "record", "-c", str(config_path),
                                     "-o", str(log), "--max-frames", "40", "--duration", "60"],
                                    cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        planner_cmd = DB.get_message_by_name("SteeringCmdPlanner")
        k = 0
        while recorder.poll() is None and k < 2000:
            data = planner_cmd.encode({"SCMD": 1.0, "EN": 1, "CLEAR": 0, "IGNORE": 0, "QUIET": 0, "CMD_TYPE": 0,
                                       "SVEL": 0, "COUNT": k % 256})
            sender.send(can.Message(arbitration_id=planner_cmd.frame_id, is_extended_id=False, data=data))
            k += 1
            time.sleep(0.01)
        out, err = recorder.communicate(timeout=30)
        sender.shutdown()
        assert recorder.returncode == 0, err
        assert '"frames": 40' in out
        frames = list(can.LogReader(str(log)))
        assert len(frames) == 40 and all(f.arbitration_id == planner_cmd.frame_id for f in frames)
    finally:
        if recorder is not None and recorder.poll() is None:
            recorder.kill()
        server.terminate()
        server.wait(timeout=10)


def test_socketcan_kernel_drop_counters_are_reported(tmp_path):
    """The kernel's rx_dropped/rx_over_errors of a SocketCAN interface, read from sysfs at start and end.

    The sysfs tree is a directory here (this machine has no SocketCAN); on a car it is /sys/class/net.
    """
    from dbw_gateway.learn.record import interface_drop_counters

    stats = tmp_path / "can0" / "statistics"
    stats.mkdir(parents=True)
    for name, value in (("rx_dropped", 5), ("rx_over_errors", 1), ("rx_fifo_errors", 0)):
        (stats / name).write_text(f"{value}\n")
    assert interface_drop_counters("socketcan", "can0", tmp_path) == {
        "rx_dropped": 5, "rx_over_errors": 1, "rx_fifo_errors": 0}
    assert interface_drop_counters("virtual", "can0", tmp_path) is None
    tag = uuid.uuid4().hex[:8]
    bus = can.Bus(interface="virtual", channel=f"k-{tag}")
    recorder = BusRecorder({0: bus}, tmp_path / "r.log", DB, 0, "SteeringCmd",
                           interfaces={0: ("socketcan", "can0")}, sysfs_net=tmp_path)
    (stats / "rx_dropped").write_text("9\n")      # the kernel dropped 4 frames while recording
    recorder.stop()
    bus.shutdown()
    summary = recorder.summary()
    assert summary["drops"]["interface"]["0"] == {"rx_dropped": 4, "rx_over_errors": 0, "rx_fifo_errors": 0}
    assert not summary["lossless"]


VCAN_PROBLEM = vcan0_problem()


@pytest.mark.vcan
@pytest.mark.skipif(VCAN_PROBLEM is not None, reason=f"vcan test skipped: {VCAN_PROBLEM}")
def test_recorder_on_vcan0_reads_kernel_counters(tmp_path):
    bus = can.Bus(interface="socketcan", channel="vcan0")
    tx = can.Bus(interface="socketcan", channel="vcan0")
    recorder = BusRecorder({0: bus}, tmp_path / "v.blf", DB, 0, "SteeringCmd", max_frames=50,
                           interfaces={0: ("socketcan", "vcan0")})
    try:
        for k in range(50):
            tx.send(_command(k, 0.0))
            time.sleep(0.001)
        recorder.wait(10.0)
    finally:
        recorder.stop()
        bus.shutdown()
        tx.shutdown()
    summary = recorder.summary()
    assert summary["frames"] == 50 and summary["drops"]["counter_missing"] == 0
    assert isinstance(summary["drops"]["interface"]["0"], dict)
