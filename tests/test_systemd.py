"""The systemd side: the units verify, say what the issue asks, and their hardening holds at run time.

`systemd-analyze verify` needs every ExecStart binary to exist, so the test verifies copies of the
units whose /usr/local/bin/dbw-gateway is rewritten to this environment's console script.
"""

from __future__ import annotations

import ctypes
import os
import platform
import shutil
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from dbw_gateway.sdnotify import SystemdNotifier, watchdog_interval_s
from tests.support_config import REPO

UNIT = REPO / "systemd" / "dbw-gateway.service"
CANGW_UNIT = REPO / "systemd" / "dbw-gateway-cangw.service"
CONSOLE_SCRIPT = Path(sys.executable).parent / "dbw-gateway"
SYSTEMD_ANALYZE = shutil.which("systemd-analyze")


def unit_settings(path: Path) -> dict[str, list[str]]:
    settings: dict[str, list[str]] = {}
    for line in path.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith(("#", ";", "[")) and "=" in line:
            key, value = line.split("=", 1)
            settings.setdefault(key, []).append(value)
    return settings


@pytest.mark.skipif(SYSTEMD_ANALYZE is None, reason="systemd-analyze is not installed")
@pytest.mark.skipif(not CONSOLE_SCRIPT.exists(), reason=f"no console script at {CONSOLE_SCRIPT}")
def test_units_pass_systemd_analyze_verify(tmp_path: Path) -> None:
    for unit in (UNIT, CANGW_UNIT):
        (tmp_path / unit.name).write_text(unit.read_text().replace("/usr/local/bin/dbw-gateway",
                                                                   str(CONSOLE_SCRIPT)))
    proc = subprocess.run([SYSTEMD_ANALYZE, "verify", *(str(tmp_path / u.name) for u in (UNIT, CANGW_UNIT))],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    ours = [line for line in proc.stderr.splitlines() if str(tmp_path) in line]
    assert ours == [], "systemd-analyze warned about our units"


@pytest.mark.skipif(SYSTEMD_ANALYZE is None, reason="systemd-analyze is not installed")
def test_unit_exposure_is_low(tmp_path: Path) -> None:
    unit = tmp_path / UNIT.name
    unit.write_text(UNIT.read_text().replace("/usr/local/bin/dbw-gateway", str(CONSOLE_SCRIPT)))
    proc = subprocess.run([SYSTEMD_ANALYZE, "security", "--offline=yes", "--no-pager", str(unit)],
                          capture_output=True, text=True, timeout=60)
    if proc.returncode != 0 and "offline" in proc.stderr:
        pytest.skip("this systemd-analyze has no offline security mode")
    line = next(line for line in proc.stdout.splitlines() if "Overall exposure level" in line)
    exposure = float(line.split(":")[1].split()[0])
    assert exposure <= 1.6, line     # measured 1.6 with systemd 252 (docs/deployment.md quotes it)


def test_unit_says_what_the_service_needs() -> None:
    s = unit_settings(UNIT)
    assert s["Type"] == ["notify"] and s["NotifyAccess"] == ["main"] and s["WatchdogSec"] == ["2"]
    assert s["Restart"] == ["on-failure"]
    # exit 2 (configuration error) is not restarted; 3 (bus gone) and 4 (telemetry) are
    from dbw_gateway.errors import EXIT_BUS, EXIT_CONFIG, EXIT_TELEMETRY
    assert s["RestartPreventExitStatus"] == [str(EXIT_CONFIG)] and len({EXIT_CONFIG, EXIT_BUS, EXIT_TELEMETRY}) == 3
    # telemetry is loopback-only in every shipped config: the kernel enforces it too
    assert s["IPAddressAllow"] == ["localhost"] and s["IPAddressDeny"] == ["any"]
    assert s["StateDirectory"] == ["dbw-gateway"]
    assert s["User"] == ["dbw"] and "DynamicUser" not in s
    assert s["ExecStart"] == ["/usr/local/bin/dbw-gateway -v run --config /etc/dbw-gateway/gateway.yaml"]
    assert s["ExecReload"] == ["/bin/kill -HUP $MAINPID"]
    for key in ("NoNewPrivileges", "ProtectHome", "PrivateTmp", "LockPersonality", "MemoryDenyWriteExecute",
                "ProtectKernelTunables", "ProtectKernelModules", "ProtectKernelLogs", "ProtectControlGroups"):
        assert s[key] == ["yes"], key
    assert s["ProtectSystem"] == ["strict"]
    assert s["CapabilityBoundingSet"] == [""]
    assert s["RestrictAddressFamilies"] == ["AF_CAN AF_UNIX AF_INET AF_INET6 AF_NETLINK"]
    assert s["SystemCallFilter"][0] == "@system-service"


def test_unit_asks_for_realtime_scheduling_in_a_way_that_cannot_stop_the_start() -> None:
    """SCHED_FIFO is requested by the daemon itself (it logs a refusal and runs on), allowed by an
    RLIMIT_RTPRIO that covers its priority; never by CPUSchedulingPolicy=, whose refusal fails the
    start (214/SETSCHEDULER)."""
    from dbw_gateway import realtime
    s = unit_settings(UNIT)
    assert "CPUSchedulingPolicy" not in s and "CPUSchedulingPriority" not in s
    assert s["RestrictRealtime"] == ["no"]
    (env,) = s["Environment"]
    name, _, value = env.partition("=")
    assert name == realtime.ENV
    settings = realtime.parse(value)
    assert settings.policy == "fifo" and settings.priority == realtime.DEFAULT_RT_PRIORITY
    assert int(s["LimitRTPRIO"][0]) >= settings.priority
    assert s["Nice"] == ["-5"]          # what applies where the policy is refused


def _mdwe_supported() -> bool:
    libc = ctypes.CDLL(None, use_errno=True)
    return libc.prctl(66, 0, 0, 0, 0) >= 0   # PR_GET_MDWE: Linux >= 6.3


# The two ways systemd implements MemoryDenyWriteExecute=yes. `mdwe`: PR_SET_MDWE with
# PR_MDWE_REFUSE_EXEC_GAIN (newer systemd on Linux >= 6.3). `seccomp`: the filter of older systemd
# (seccomp_memory_deny_write_execute), stricter: mmap with PROT_WRITE|PROT_EXEC and any
# mprotect/pkey_mprotect with PROT_EXEC fail with EPERM. Hand-written BPF for x86_64.
_W_X_RULES = {
    "mdwe": """
        assert libc.prctl(65, 1, 0, 0, 0) == 0, ctypes.get_errno()     # PR_SET_MDWE, REFUSE_EXEC_GAIN
    """,
    "seccomp": """
        class Filter(ctypes.Structure):
            _fields_ = [("code", ctypes.c_uint16), ("jt", ctypes.c_uint8), ("jf", ctypes.c_uint8),
                        ("k", ctypes.c_uint32)]
        class Prog(ctypes.Structure):
            _fields_ = [("len", ctypes.c_uint16), ("filter", ctypes.POINTER(Filter))]
        LD, JEQ, AND, RET = 0x20, 0x15, 0x54, 0x06          # BPF_LD|W|ABS, JMP|JEQ|K, ALU|AND|K, RET|K
        ALLOW, EPERM = 0x7FFF0000, 0x00050001
        prog = [(LD, 0, 0, 4), (JEQ, 0, 4, 0xC000003E),      # arch == x86_64, else allow
                (LD, 0, 0, 0), (JEQ, 3, 0, 9), (JEQ, 5, 0, 10), (JEQ, 4, 0, 329),   # mmap, mprotect, pkey_
                (RET, 0, 0, ALLOW),
                (LD, 0, 0, 32), (AND, 0, 0, 6), (JEQ, 4, 3, 6),  # mmap: prot & (W|X) == W|X -> EPERM
                (LD, 0, 0, 32), (AND, 0, 0, 4), (JEQ, 1, 0, 4),  # mprotect: prot & X -> EPERM
                (RET, 0, 0, ALLOW), (RET, 0, 0, EPERM)]
        arr = (Filter * len(prog))(*[Filter(*p) for p in prog])
        assert libc.prctl(38, 1, 0, 0, 0) == 0                          # PR_SET_NO_NEW_PRIVS
        assert libc.prctl(22, 2, ctypes.byref(Prog(len(prog), arr)), 0, 0) == 0, ctypes.get_errno()
        probe = mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE)
        view = (ctypes.c_char * 4096).from_buffer(probe)
        assert libc.mprotect(ctypes.c_void_p(ctypes.addressof(view)), 4096, 5) == -1  # PROT_READ|EXEC
        del view
    """,
}


def _rule_problem(rule: str) -> str | None:
    if rule == "mdwe" and not _mdwe_supported():
        return "kernel has no PR_SET_MDWE (Linux >= 6.3)"
    if rule == "seccomp" and platform.machine() != "x86_64":
        return "the hand-written seccomp filter is for x86_64"
    return None


@pytest.mark.parametrize("rule", sorted(_W_X_RULES))
def test_runtime_works_under_memory_deny_write_execute(tmp_path: Path, rule: str) -> None:
    """MemoryDenyWriteExecute=yes is only set because this passes: the gateway's runtime (onnxruntime
    inference, cantools, python-can, a Zenoh session) under the same W^X rule as systemd's."""
    problem = _rule_problem(rule)
    if problem:
        pytest.skip(problem)
    script = textwrap.dedent("""
        import ctypes, mmap, sys
        libc = ctypes.CDLL(None, use_errno=True)
    """) + textwrap.dedent(_W_X_RULES[rule]) + textwrap.dedent(f"""
        sys.path.insert(0, {str(REPO)!r})
        try:
            mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC)
            raise SystemExit("W+X mapping was allowed: the rule is not active")
        except PermissionError:
            pass
        import numpy as np, can, cantools
        from tests.onnx_models import write_mlp_model, make_metadata, mlp_reference
        from dbw_gateway.predictor import OnnxPredictor
        from dbw_gateway.telemetry.zenoh_session import open_session
        meta = make_metadata()
        path, weights = write_mlp_model({str(tmp_path / "m.onnx")!r}, meta)
        x = np.linspace(-1, 1, meta.input_width, dtype=np.float32)
        got = OnnxPredictor(path, meta).predict(x)
        assert abs(got - float(mlp_reference(weights, x[None, :])[0, 0])) < 1e-5
        db = cantools.database.load_file({str(REPO / "dbc" / "dbw_steering.dbc")!r}, strict=True)
        db.get_message_by_name("SteeringCmd").encode({{"SCMD": 1.0, "EN": 1, "CLEAR": 0, "IGNORE": 0,
            "QUIET": 0, "CMD_TYPE": 0, "SVEL": 0, "COUNT": 1}})
        bus = can.Bus(interface="virtual", channel="mdwe"); bus.shutdown()
        session = open_session("peer", ["tcp/127.0.0.1:{_free_port()}"], [], False)
        session.put("dbw/mdwe/probe", b"ok"); session.close()
        print("W^X-OK")
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "W^X-OK" in proc.stdout


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("script", ["install.sh", "vcan-setup.sh"])
def test_shell_scripts_parse(script: str) -> None:
    path = REPO / "systemd" / script
    assert os.access(path, os.X_OK)
    assert subprocess.run(["sh", "-n", str(path)], capture_output=True, timeout=10).returncode == 0


def test_install_script_creates_the_user_and_config_dir() -> None:
    text = (REPO / "systemd" / "install.sh").read_text()
    assert "useradd --system" in text and "/usr/sbin/nologin" in text
    assert "install -d -m 0750 -o root -g dbw \"$etc\"" in text


# ----------------------------------------------------------------------------------- sd_notify


def test_notifier_without_notify_socket_is_a_no_op(monkeypatch) -> None:
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    notifier = SystemdNotifier()
    assert not notifier.enabled and notifier.ready() is False and notifier.watchdog() is False


@pytest.mark.parametrize("abstract", [False, True])
def test_notifier_sends_the_protocol(tmp_path: Path, abstract: bool) -> None:
    receiver = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    if abstract:
        name = f"dbw-sd-{os.getpid()}"
        receiver.bind("\0" + name)
        address = "@" + name
    else:
        address = str(tmp_path / "n")
        receiver.bind(address)
    receiver.settimeout(2)
    notifier = SystemdNotifier(address)
    try:
        assert notifier.ready(status="up")
        assert receiver.recv(1024) == b"READY=1\nSTATUS=up"
        notifier.watchdog()
        assert receiver.recv(1024) == b"WATCHDOG=1"
        notifier.status("a\nb")
        assert receiver.recv(1024) == b"STATUS=a b"
        notifier.reloading()
        fields = dict(line.split("=") for line in receiver.recv(1024).decode().splitlines())
        assert fields["RELOADING"] == "1" and int(fields["MONOTONIC_USEC"]) > 0
        notifier.stopping()
        assert receiver.recv(1024) == b"STOPPING=1"
    finally:
        notifier.close()
        receiver.close()


def test_notifier_survives_a_vanished_socket(tmp_path: Path) -> None:
    notifier = SystemdNotifier(str(tmp_path / "gone"))
    assert notifier.enabled and notifier.watchdog() is False   # logged, not raised
    assert notifier.watchdog() is False and notifier.failures == 2


@pytest.mark.parametrize(("env", "expected"), [
    ({}, None),
    ({"WATCHDOG_USEC": "2000000"}, 1.0),
    ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())}, 1.0),
    ({"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": "1"}, None),    # meant for another process
    ({"WATCHDOG_USEC": "zero"}, None),
    ({"WATCHDOG_USEC": "0"}, None),
])
def test_watchdog_interval_is_half_of_watchdog_usec(env: dict, expected) -> None:
    assert watchdog_interval_s(env) == expected
