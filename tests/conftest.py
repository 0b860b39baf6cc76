"""Shared fixtures: repository paths, the telemetry test gateway."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DBC_PATH = REPO / "dbc" / "dbw_steering.dbc"
DEFAULT_CONFIG = REPO / "config" / "gateway.yaml"


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def dbc_path() -> Path:
    return DBC_PATH


def vcan0_problem() -> str | None:
    """Why the vcan0 tests cannot run here (None when they can): the reason their skip prints."""
    if not hasattr(socket, "AF_CAN"):
        return "this Python has no AF_CAN"
    try:
        probe = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"the kernel has no SocketCAN (socket(AF_CAN) failed: {exc.strerror})"
    probe.close()
    if not Path("/sys/class/net/vcan0").exists():
        return "no vcan0 interface (sudo systemd/vcan-setup.sh)"
    if Path("/sys/class/net/vcan0/operstate").read_text().strip() not in ("up", "unknown"):
        return "vcan0 is down (sudo ip link set up vcan0)"
    return None


@pytest.fixture
def rig(tmp_path: Path):
    """A real gateway publishing telemetry on loopback Zenoh (tests/telemetry_support.GatewayRig).

    tests/test_loop.py has a `rig` of its own (bus rig), which overrides this one there.
    """
    from tests.telemetry_support import GatewayRig

    gateway = GatewayRig(tmp_path)
    yield gateway
    gateway.close()
