"""The real daemon as a child process, and what plays its surroundings: python-can-remote bus
servers on 127.0.0.1, systemd's notify socket, and a scripted planner and ECU at 20 Hz.

A test runs the daemon with `with run_daemon(config, log, notify=...) as proc:` (started, READY=1,
always stopped); the `servers` and `notify` fixtures are in tests/conftest.py."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import cantools

from tests.support_config import DBC, REPO, config_data, error_model, free_port, write_config

GATEWAY = [sys.executable, "-m", "dbw_gateway.cli"]
CYCLE_S = 0.05
KP = 0.4

REPORT = {"CMD": 0.0, "TMODE": 0, "TORQUE": 0.5, "ENABLED": 1, "OVERRIDE": 0, "FLTPWR": 0, "FLTWDC": 0,
          "FLTBUS1": 0, "FLTBUS2": 0, "FLTCAL": 0, "TMOUT": 0, "SPEED": 36.0}
COMMAND = {"EN": 1, "CLEAR": 0, "IGNORE": 0, "QUIET": 1, "CMD_TYPE": 0, "SVEL": 100}


def wait_until(predicate, timeout: float, what: str, interval: float = 0.02):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def paced(period_s: float, stop: threading.Event) -> Iterator[None]:
    """Yield once every `period_s` on a fixed grid until `stop` is set.

    A planner and an ECU send at a fixed rate: the next tick is due a period after the previous one was
    due, not after the work, so the scripted 20 Hz neither drifts with the sending time nor stalls a
    close() (the wait is on `stop`)."""
    next_t = time.monotonic()
    while not stop.is_set():
        yield
        next_t += period_s
        stop.wait(max(0.0, next_t - time.monotonic()))


# python-can imports asammdf (with pandas and sympy) whenever it is installed: about 1 s and 80 MiB for
# each server, for a log format a bus server never uses. Kept out as the CLI keeps it out (gateway/cli.py).
_CAN_REMOTE_MAIN = ("import runpy, sys; sys.modules['asammdf'] = None; "
                    "runpy.run_module('can_remote', run_name='__main__', alter_sys=True)")


def can_remote_command(channel: str, port: int) -> list[str]:
    """The command line of `python -m can_remote -i virtual -c CHANNEL -H 127.0.0.1 -p PORT`."""
    return [sys.executable, "-c", _CAN_REMOTE_MAIN, "-i", "virtual", "-c", channel, "-H", "127.0.0.1",
            "-p", str(port)]


class RemoteCanServer:
    """`python -m can_remote -i virtual -c NAME -H 127.0.0.1 -p PORT` as a child process."""

    def __init__(self, log_dir: Path, name: str | None = None):
        self.name = name or f"ch-{uuid.uuid4().hex[:8]}"
        self.port = free_port()
        self.log = open(log_dir / f"can_remote_{self.name}.log", "w")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(can_remote_command(self.name, self.port), stdout=self.log,
                                     stderr=subprocess.STDOUT)
        wait_until(self._listening, 15.0, f"can_remote on port {self.port}")

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/"

    def _listening(self) -> bool:
        if self.proc.poll() is not None:
            raise AssertionError(f"can_remote exited with {self.proc.returncode}")
        try:
            socket.create_connection(("127.0.0.1", self.port), 0.2).close()
            return True
        except OSError:
            return False

    def bus(self) -> can.BusABC:
        return can.Bus(interface="remote", channel=self.url)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.log.close()


SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)   # Linux's value; the socket module lacks the name


def queued_monotonic(ancillary: list[tuple[int, int, bytes]]) -> float:
    """The monotonic time at which the kernel queued a datagram, from its SO_TIMESTAMPNS stamp."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
            seconds, nanoseconds = struct.unpack("qq", data[:16])
            return seconds + nanoseconds * 1e-9 - (time.time() - time.monotonic())
    raise RuntimeError("the notify socket's datagram came without its kernel time stamp")


class NotifyListener:
    """Plays systemd: a unix datagram socket whose path goes into NOTIFY_SOCKET."""

    def __init__(self, abstract: bool = False):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        if abstract:
            name = f"dbw-test-{uuid.uuid4().hex[:12]}"
            self.sock.bind("\0" + name)
            self.address = "@" + name
        else:
            self._dir = tempfile.mkdtemp(prefix="dbwn", dir="/tmp")   # short: sun_path is 108 bytes
            self.address = os.path.join(self._dir, "notify")
            self.sock.bind(self.address)
        self.sock.settimeout(0.05)
        # The kernel stamps each datagram as it is queued: a listener thread starved by a test's own
        # load (a flood sent from this process) must not make a punctual ping look late.
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.messages: list[dict[str, str]] = []
        self.times: list[float] = []          # monotonic time the kernel queued each message (watchdog gaps)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data, ancillary, _, _ = self.sock.recvmsg(4096, socket.CMSG_SPACE(16))
            except (TimeoutError, OSError):
                continue
            queued = queued_monotonic(ancillary)
            fields = dict(line.split("=", 1) for line in data.decode().splitlines() if "=" in line)
            with self._lock:
                self.messages.append(fields)
                self.times.append(queued)

    def count(self, key: str, value: str | None = None) -> int:
        with self._lock:
            return sum(1 for m in self.messages if key in m and (value is None or m[key] == value))

    def keys_in_order(self) -> list[str]:
        with self._lock:
            return [k for m in self.messages for k in m if k in ("READY", "RELOADING", "STOPPING")]

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.sock.close()
        if not self.address.startswith("@"):
            with contextlib.suppress(OSError):
                os.unlink(self.address)
                os.rmdir(self._dir)


class Drive:
    """A scripted planner and ECU on remote buses: 20 Hz report + command, and the ECU's view."""

    def __init__(self, planner_server: RemoteCanServer, vehicle_server: RemoteCanServer):
        db = cantools.database.load_file(str(DBC), strict=True)
        self.cmd = db.get_message_by_name("SteeringCmd")
        self.report = db.get_message_by_name("SteeringReport")
        self.planner = planner_server.bus()
        self.ecu = vehicle_server.bus()
        self.u2_deg = 10.0
        self.angle_deg = 5.0
        self.report_signals: dict = {}
        self.send_commands = True
        self.at_ecu: list[tuple[float, dict]] = []      # (monotonic, decoded 0x064)
        self.at_planner: list[can.Message] = []
        self.sent_counts: list[int] = []
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._tick, daemon=True),
                         threading.Thread(target=self._read, args=(self.ecu, True), daemon=True),
                         threading.Thread(target=self._read, args=(self.planner, False), daemon=True)]
        for t in self._threads:
            t.start()

    def _tick(self) -> None:
        count = 0
        for _ in paced(CYCLE_S, self._stop):
            values = {**REPORT, "ANGLE": self.angle_deg, **self.report_signals}
            self.ecu.send(can.Message(arbitration_id=0x065, is_extended_id=False, data=self.report.encode(values)))
            if self.send_commands:
                data = self.cmd.encode({**COMMAND, "SCMD": self.u2_deg, "COUNT": count % 256})
                self.planner.send(can.Message(arbitration_id=0x064, is_extended_id=False, data=data))
                self.sent_counts.append(count % 256)
                count += 1

    def _read(self, bus: can.BusABC, is_ecu: bool) -> None:
        while not self._stop.is_set():
            try:
                msg = bus.recv(0.05)
            except Exception:
                return
            if msg is None:
                continue
            if is_ecu and msg.arbitration_id == 0x064:
                self.at_ecu.append((time.monotonic(), self.cmd.decode(msg.data)))
            elif not is_ecu:
                self.at_planner.append(msg)

    def scmd_since(self, t: float) -> list[float]:
        return [d["SCMD"] for ts, d in list(self.at_ecu) if ts >= t]

    def wait_for_scmd(self, value: float, timeout: float = 10.0, n: int = 3) -> None:
        """Until the last n commands at the ECU carry `value`."""
        def ok() -> bool:
            recent = [d["SCMD"] for _, d in list(self.at_ecu)[-n:]]
            return len(recent) == n and all(abs(v - value) < 0.051 for v in recent)
        wait_until(ok, timeout, f"SCMD {value} at the ECU (last: {[d['SCMD'] for _, d in self.at_ecu[-5:]]})")

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(2)
        for bus in (self.planner, self.ecu):
            with contextlib.suppress(Exception):
                bus.shutdown()


def gateway_config(tmp_path: Path, planner: RemoteCanServer, vehicle: RemoteCanServer, *,
                   kp: float = KP, telemetry_port: int | None = None, name: str = "gw.yaml",
                   model: Path | None = None) -> Path:
    data = config_data(model or error_model(tmp_path), telemetry_port=telemetry_port)
    data["buses"] = {"planner": {"interface": "remote", "channel": planner.url},
                     "vehicle": {"interface": "remote", "channel": vehicle.url}}
    data["compensator"].update(kp=kp, ki=0.0, kd=0.0)
    return write_config(tmp_path / name, data)


def start_gateway(config: Path, log_path: Path, env: dict[str, str] | None = None) -> subprocess.Popen:
    """`dbw-gateway -v run --config CONFIG`, stdout and stderr into `log_path`; no wait, no stop
    (run_daemon does both)."""
    log = open(log_path, "w")  # noqa: SIM115 - the child owns it
    proc = subprocess.Popen([*GATEWAY, "-v", "run", "--config", str(config)], stdout=log,
                            stderr=subprocess.STDOUT, cwd=REPO, env={**os.environ, **(env or {})})
    log.close()
    return proc


def stop_process(proc: subprocess.Popen) -> None:
    """SIGKILL and reap, if still running: a teardown for a process whose own stop is not under test."""
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def _tail(path: Path, lines: int = 40) -> str:
    """The last lines of a daemon's log, for a failure message (the whole log of a flood test is long)."""
    try:
        text = path.read_text(errors="replace")
    except OSError as exc:
        return f"({path}: {exc.strerror})"
    return "\n".join(text.splitlines()[-lines:])


class Daemon:
    """A running `dbw-gateway -v run` child: its process, and its log (stdout and stderr, one file)."""

    def __init__(self, proc: subprocess.Popen, log_path: Path) -> None:
        self.proc = proc
        self.log_path = log_path

    @property
    def pid(self) -> int:
        return self.proc.pid

    def log(self) -> str:
        return self.log_path.read_text()

    def send_signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def poll(self) -> int | None:
        return self.proc.poll()

    def wait(self, timeout: float) -> int:
        """The exit code; subprocess.TimeoutExpired when it is still running after `timeout` s."""
        return self.proc.wait(timeout)

    def stop(self, timeout: float = 15.0) -> int:
        """SIGTERM (what systemd sends), then SIGKILL if it has not exited within `timeout` s: the
        teardown of a test, so that a hung shutdown neither leaks the process nor hangs the suite."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


@contextlib.contextmanager
def run_daemon(config: Path, log_path: Path, *, notify: NotifyListener | None = None,
               watchdog_usec: int | None = None, ready_timeout: float = 30.0,
               stop_timeout: float = 15.0) -> Iterator[Daemon]:
    """The real daemon for the length of a `with` block: started, ready, and always stopped.

    With `notify` the test plays systemd (NOTIFY_SOCKET, and WATCHDOG_USEC when given) and the block
    begins once the process has sent a new READY=1; it fails at once, with the log, if the process
    exits first. Without `notify` there is no readiness signal: the block begins at the start and the
    test waits for what it needs (frames through the gateway). On leaving the block a process still
    running gets Daemon.stop(stop_timeout); when the block raised, the log's tail goes to stderr, which
    pytest shows with the failure."""
    env = {} if notify is None else {"NOTIFY_SOCKET": notify.address}
    if watchdog_usec is not None:
        env["WATCHDOG_USEC"] = str(watchdog_usec)
    readies = 0 if notify is None else notify.count("READY", "1")
    daemon = Daemon(start_gateway(config, log_path, env), log_path)
    try:
        if notify is not None:
            wait_until(lambda: notify.count("READY", "1") > readies or daemon.poll() is not None,
                       ready_timeout, "READY=1")
            assert daemon.poll() is None, f"exited {daemon.poll()} before READY=1:\n{_tail(log_path)}"
        yield daemon
    except BaseException:
        print(f"--- {log_path} (the daemon's last lines)\n{_tail(log_path)}", file=sys.stderr)
        raise
    finally:
        daemon.stop(stop_timeout)
