"""End to end across processes: python-can-remote buses, the real `dbw-gateway run`, a scripted
planner and ECU in this process, and the gateway's telemetry received in a separate Zenoh session.

Network: loopback only. The gateway listens on tcp/127.0.0.1:<free port>; the test's Zenoh session
is a peer that connects to exactly that endpoint, with multicast scouting off.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from contextlib import closing
from pathlib import Path

import pytest
import yaml

from dbw_gateway.telemetry import schema
from dbw_gateway.telemetry.zenoh_session import open_session
from tests.support_config import free_port
from tests.support_daemon import Drive, gateway_config, run_daemon, wait_until

VEHICLE = "e2e"


class Subscriber:
    """A separate Zenoh session collecting the gateway's cycle and status records."""

    def __init__(self, endpoint: str):
        self.session = open_session("peer", [], [endpoint], multicast_scouting=False)
        self.cycles: list[dict] = []
        self.statuses: list[dict] = []
        self._lock = threading.Lock()
        base = f"dbw/{VEHICLE}/gateway"
        self._subs = [self.session.declare_subscriber(f"{base}/cycle", self._on(self.cycles)),
                      self.session.declare_subscriber(f"{base}/status", self._on(self.statuses))]
        self.status_key = f"{base}/status"

    def _on(self, into: list[dict]):
        def handler(sample) -> None:
            record = schema.decode(sample.payload.to_bytes())
            with self._lock:
                into.append(record)
        return handler

    def snapshot(self) -> tuple[list[dict], list[dict]]:
        with self._lock:
            return list(self.cycles), list(self.statuses)

    def query_status(self) -> list[dict]:
        replies = []
        for reply in self.session.get(self.status_key, timeout=5.0):
            if reply.ok is not None:
                replies.append(schema.decode(reply.ok.payload.to_bytes()))
        return replies

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.session.close()


@pytest.mark.slow
def test_end_to_end_over_remote_can_and_zenoh(tmp_path: Path, servers, notify) -> None:
    planner, vehicle = servers
    port = free_port()
    config = gateway_config(tmp_path, planner, vehicle, telemetry_port=port)
    data = yaml.safe_load(config.read_text())
    data["telemetry"]["vehicle_id"] = VEHICLE
    config.write_text(yaml.safe_dump(data, sort_keys=False))
    with run_daemon(config, tmp_path / "gw.log", notify=notify) as proc, \
            closing(Subscriber(f"tcp/127.0.0.1:{port}")) as sub, closing(Drive(planner, vehicle)) as drive:
        # compensated: on the wire 10 + 0.4·5 = 12 deg, in telemetry the same in rad
        drive.wait_for_scmd(12.0)
        def compensated() -> list[dict]:
            return [c for c in sub.snapshot()[0] if c["mode"] in ("PI", "PD")]
        wait_until(lambda: len(compensated()) >= 3, 10.0, "compensated cycle records over Zenoh")
        record = compensated()[-1]
        assert record["v"].startswith("1.") and record["reason"] == ""
        assert record["u2"] == pytest.approx(math.radians(10.0), abs=1e-6)
        assert record["e_hat"] == pytest.approx(math.radians(5.0), abs=1e-5)
        assert record["u"] == pytest.approx(math.radians(12.0), abs=1e-5)
        assert record["u1"] == pytest.approx(math.radians(2.0), abs=1e-5)
        assert record["angle"] == pytest.approx(math.radians(5.0), abs=1e-6)
        assert record["speed"] == pytest.approx(10.0, abs=1e-6)
        assert 0 < record["latency_s"] < 1.0
        seqs = [c["seq"] for c in sub.snapshot()[0]]
        assert seqs == sorted(seqs)

        # driver override: pass-through on the wire, and telemetry says why
        drive.report_signals = {"OVERRIDE": 1}
        drive.wait_for_scmd(10.0)
        wait_until(lambda: any(c["reason"] == "override" for c in sub.snapshot()[0]), 5.0,
                   "an override record")
        override = [c for c in sub.snapshot()[0] if c["reason"] == "override"][-1]
        assert override["mode"] == "passthrough" and override["u"] == override["u2"] and override["u1"] == 0

        # the 1 Hz status and the queryable
        wait_until(lambda: any(s["passthrough"].get("override", 0) > 0 for s in sub.snapshot()[1]), 5.0,
                   "a status counting the override")
        status = sub.snapshot()[1][-1]
        assert status["frames_in"] > 0 and status["frames_out"] > 0 and status["frames_forwarded"] > 0
        assert status["model_id"].startswith("tdnn-") and status["frames_bad"] == 0
        (reply,) = sub.query_status()
        assert reply["model_id"] == status["model_id"] and reply["frames_out"] >= status["frames_out"]

        # reports reach the planner through the bridge, unchanged
        assert any(m.arbitration_id == 0x065 for m in drive.at_planner)

        # the planner stops: no command frames and no cycle records any more
        drive.send_commands = False
        time.sleep(0.2)
        n_ecu, n_cycles = len(drive.at_ecu), len(sub.snapshot()[0])
        time.sleep(0.5)
        assert len(drive.at_ecu) == n_ecu and len(sub.snapshot()[0]) == n_cycles

        proc.send_signal(signal.SIGTERM)
        assert proc.wait(15) == 0
    assert "Traceback" not in proc.log()
