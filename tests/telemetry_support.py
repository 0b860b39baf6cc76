"""A real gateway publishing telemetry, for the telemetry and tools tests.

`GatewayRig` builds the runtime's `GatewayLoop` (dbw_gateway.loop.build_gateway) from the repository's
config with a real ONNX test model, python-can virtual buses and a real `TelemetryPublisher` on a
free loopback port; a scripted planner and ECU (cantools-encoded frames) drive it, so every cycle
record the tools see was made by the real core from real frames.
"""

from __future__ import annotations

import subprocess
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import can
import yaml
import zenoh

from dbw_gateway.config import load_config
from dbw_gateway.loop import build_gateway
from dbw_gateway.telemetry import schema
from dbw_gateway.telemetry.publisher import TelemetryPublisher
from dbw_gateway.telemetry.settings import TelemetrySettings
from dbw_gateway.telemetry.zenoh_session import open_session
from tests.onnx_models import write_mlp_model
from tests.support_config import REPO, free_port

NOMINAL_PERIOD_S = 0.05   # T: the planner commands at 20 Hz


def endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{port}"


@contextmanager
def reaped(proc: subprocess.Popen) -> Iterator[subprocess.Popen]:
    """The block runs with `proc`; whatever happens in it, the process does not outlive the test."""
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def wait_until(predicate, timeout: float = 5.0, step: float = 0.01) -> bool:
    """Poll a condition (a synchronisation helper, not a timing assertion)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step)
    return bool(predicate())


def write_gateway_config(directory: Path, port: int, status_period_s: float = 0.2) -> Path:
    """The repository's example config on fresh virtual channels, a test model and our port."""
    data = yaml.safe_load((REPO / "config" / "gateway.yaml").read_text())
    tag = uuid.uuid4().hex[:8]
    data["buses"] = {"planner": {"interface": "virtual", "channel": f"tp-{tag}"},
                     "vehicle": {"interface": "virtual", "channel": f"tv-{tag}"}}
    data["dbc"] = str(REPO / "dbc" / "dbw_steering.dbc")
    model_path, _ = write_mlp_model(directory / "tdnn_test.onnx")
    data["model"] = {"path": str(model_path), "sha256": None}
    data["adaptation"] = {"enabled": False}        # compensation from the first cycle (g = 1)
    data["telemetry"].update(listen=[endpoint(port)], connect=[], status_period_s=status_period_s)
    path = directory / "gateway.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


class GatewayRig:
    """The real gateway loop + publisher, a scripted planner and ECU on virtual buses."""

    def __init__(self, directory: Path, port: int | None = None) -> None:
        self.port = port or free_port()
        self.config_path = write_gateway_config(directory, self.port)
        self.config = load_config(self.config_path)
        self.loop = build_gateway(self.config)
        self.planner = can.Bus(**self.config.planner_bus.kwargs())
        self.ecu = can.Bus(**self.config.vehicle_bus.kwargs())
        self.db = self.config.database
        self.publisher: TelemetryPublisher | None = None
        self.count = 0
        self.loop.start()
        self.open_publisher()

    @property
    def settings(self) -> TelemetrySettings:
        return self.config.telemetry

    def open_publisher(self) -> TelemetryPublisher:
        self.publisher = TelemetryPublisher(self.settings, self.loop.status)
        self.loop.telemetry = self.publisher
        return self.publisher

    def restart_publisher(self) -> TelemetryPublisher:
        """What a gateway restart looks like to subscribers: the session closes, a new one listens."""
        assert self.publisher is not None
        self.publisher.close()
        return self.open_publisher()

    def _frame(self, name: str, **values: float) -> can.Message:
        message = self.db.get_message_by_name(name)
        data = {s.name: 0 for s in message.signals}
        data.update(values)
        return can.Message(arbitration_id=message.frame_id, data=message.encode(data), is_extended_id=False)

    def drive(self, cycles: int, period_s: float = NOMINAL_PERIOD_S) -> None:
        """`cycles` planner commands at the nominal rate, each after a fresh ECU report."""
        start = time.monotonic()
        for i in range(cycles):
            command_deg = 5.0 * ((self.count % 40) / 20.0 - 1.0)
            self.ecu.send(self._frame("SteeringReport", ANGLE=command_deg * 0.9, SPEED=30.0, TORQUE=0.5,
                                      ENABLED=1))
            self.planner.send(self._frame("SteeringCmd", SCMD=command_deg, EN=1, COUNT=self.count % 256))
            self.count += 1
            time.sleep(max(0.0, start + (i + 1) * period_s - time.monotonic()))

    def wait_for_subscriber(self, timeout: float = 5.0) -> bool:
        assert self.publisher is not None
        return wait_until(self.publisher.has_subscribers, timeout)

    def wait_published(self, timeout: float = 5.0) -> bool:
        """Until every cycle handed to the publisher has left it."""
        pub = self.publisher
        assert pub is not None
        return wait_until(lambda: pub.stats()["queued"] == 0 and pub.stats()["published"] > 0, timeout)

    def close(self) -> None:
        if self.publisher is not None:
            self.publisher.close()
        self.loop.close()
        self.planner.shutdown()
        self.ecu.shutdown()


class Collector:
    """A subscriber in its own Zenoh session, keeping (key, record) in arrival order."""

    def __init__(self, port: int, key_expr: str = "dbw/**") -> None:
        self.session = open_session("peer", [], [endpoint(port)])
        self.items: list[tuple[str, dict[str, Any]]] = []
        self._lock = threading.Lock()
        self._sub = self.session.declare_subscriber(key_expr, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        record = schema.decode(sample.payload.to_bytes())
        with self._lock:
            self.items.append((str(sample.key_expr), record))

    def records(self, leaf: str) -> list[dict[str, Any]]:
        with self._lock:
            return [r for k, r in self.items if k.endswith("/" + leaf)]

    def close(self) -> None:
        self.session.close()


class ThreadedTool:
    """Run a tool's `run(args, ...)` in a thread (in-process: its output can be captured)."""

    def __init__(self, target, *args: Any, **kwargs: Any) -> None:
        self.result: int | None = None
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._main, args=(target, args, kwargs), daemon=True)
        self._thread.start()

    def _main(self, target, args, kwargs) -> None:
        try:
            self.result = target(*args, **kwargs)
        except BaseException as exc:   # surfaced by join()
            self.error = exc

    def join(self, timeout: float = 15.0) -> int:
        self._thread.join(timeout)
        assert not self._thread.is_alive(), "tool did not finish"
        if self.error is not None:
            raise self.error
        assert self.result is not None
        return self.result


class RawStream:
    """A Zenoh publisher of hand-made records on a gateway's keys: the shape of a stream after loss
    on the network (a seq jump) or from a future gateway (another major version)."""

    def __init__(self, port: int, base_key: str = "dbw/sim/gateway") -> None:
        self.base_key = base_key
        self.session = open_session("peer", [endpoint(port)], [])
        self._publishers: dict[str, zenoh.Publisher] = {}

    def _publisher(self, leaf: str) -> zenoh.Publisher:
        if leaf not in self._publishers:
            self._publishers[leaf] = self.session.declare_publisher(f"{self.base_key}/{leaf}")
        return self._publishers[leaf]

    def wait_for_subscriber(self, leaf: str = "cycle", timeout: float = 5.0) -> bool:
        publisher = self._publisher(leaf)
        return wait_until(lambda: publisher.matching_status.matching, timeout)

    def put(self, record: dict[str, Any], leaf: str = "cycle") -> None:
        self._publisher(leaf).put(schema.encode(record))

    def close(self) -> None:
        self.session.close()


def cycle_record(seq: int, session: str = "raw0", version: str = schema.SCHEMA_VERSION) -> dict[str, Any]:
    return {"v": version, "seq": seq, "session": session, "t": seq * NOMINAL_PERIOD_S, "u2": 0.01, "e_hat": 0.0,
            "u1": 0.0, "u": 0.01, "mode": "passthrough", "reason": "warming_up", "angle": 0.0, "torque": 0.0,
            "speed": 8.0, "yaw_rate_desired": 0.0, "latency_s": 1e-4}


def tool_args(module, *argv: str):
    """A tool's argparse namespace, exactly as its command line would give it."""
    import argparse
    parser = argparse.ArgumentParser()
    module.configure(parser)
    return parser.parse_args(list(argv))
