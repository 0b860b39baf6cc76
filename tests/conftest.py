"""Shared fixtures: repository paths, the telemetry test gateway."""

from __future__ import annotations

import socket
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


class FolderNamesAreNotImportNames:
    """Refuse `import gateway` / `import tools` in the test process.

    The folders install as dbw_gateway and dbw_gateway.tools (pyproject.toml package-dir). pytest puts
    the checkout on sys.path, where the folder names would import too: a second copy of every module,
    and a name no installed wheel has. A test or module using one fails here instead.
    """

    REPLACEMENT = {"gateway": "dbw_gateway", "tools": "dbw_gateway.tools"}

    def find_spec(self, fullname, path=None, target=None):
        top = fullname.partition(".")[0]
        if path is None and top in self.REPLACEMENT:
            raise ModuleNotFoundError(f"import {self.REPLACEMENT[top]}, not {top!r} (the repository folder's "
                                      f"name; pyproject.toml package-dir)", name=fullname)
        return None


sys.meta_path.insert(0, FolderNamesAreNotImportNames())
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


@pytest.fixture()
def servers(tmp_path: Path):
    """Two python-can-remote servers on 127.0.0.1, (planner, vehicle), for a daemon test's buses."""
    from tests.support_daemon import RemoteCanServer

    planner, vehicle = RemoteCanServer(tmp_path), RemoteCanServer(tmp_path)
    yield planner, vehicle
    planner.stop()
    vehicle.stop()


@pytest.fixture()
def notify():
    """The test as systemd: a NotifyListener whose address goes into the daemon's NOTIFY_SOCKET."""
    from tests.support_daemon import NotifyListener

    listener = NotifyListener()
    yield listener
    listener.close()


@pytest.fixture
def rig(tmp_path: Path):
    """A real gateway publishing telemetry on loopback Zenoh (tests/telemetry_support.GatewayRig).

    tests/test_loop.py has a `rig` of its own (bus rig), which overrides this one there.
    """
    from tests.telemetry_support import GatewayRig

    gateway = GatewayRig(tmp_path)
    yield gateway
    gateway.close()
