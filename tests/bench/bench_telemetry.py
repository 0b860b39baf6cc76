"""Telemetry benchmark: what publish_cycle costs the control thread, and loopback latency.

    python tests/bench/bench_telemetry.py

1. publish_cycle on the caller's thread (p50 / p99 / max, µs), a core-shaped record, with no
   subscriber and with a subscriber in another Zenoh session: paced at 50 Hz (the nominal command
   rate; the sender thread runs between calls) and as a tight burst (the sender competes for the GIL).
2. End-to-end latency publish_cycle → subscriber callback over tcp/127.0.0.1 (p50 / p99, ms):
   a subscriber session in this process, and the `record` tool as a separate process.
"""

from __future__ import annotations

import json
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from dbw_gateway.telemetry import schema  # noqa: E402
from dbw_gateway.telemetry.publisher import TelemetryPublisher  # noqa: E402
from dbw_gateway.telemetry.settings import TelemetrySettings  # noqa: E402
from dbw_gateway.telemetry.zenoh_session import open_session  # noqa: E402


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def core_record(i: int) -> dict:
    """The shape and size of dbw_gateway.core's record."""
    return {"t": time.monotonic(), "u2": 0.0123 * i, "e_hat": 0.00456, "u1": 0.00182, "u": 0.01412,
            "mode": "PI", "reason": "", "angle": 0.0119, "torque": 0.5, "speed": 8.3333,
            "yaw_rate_desired": 0.0031, "latency_s": 2.1e-5, "unix_send": time.time()}


def percentiles(samples: list[float]) -> tuple[float, float, float]:
    ordered = sorted(samples)
    return (ordered[len(ordered) // 2], ordered[min(len(ordered) - 1, int(len(ordered) * 0.99))], ordered[-1])


def caller_cost(publisher: TelemetryPublisher, n: int, pace_s: float, phase: str = "") -> list[float]:
    costs = []
    for i in range(n):
        record = core_record(i)
        record["phase"] = phase
        t0 = time.perf_counter()
        publisher.publish_cycle(record)
        costs.append(time.perf_counter() - t0)
        if pace_s:
            time.sleep(pace_s)
    return costs


def report_cost(label: str, costs: list[float]) -> None:
    p50, p99, worst = percentiles(costs)
    print(f"publish_cycle {label:<38} n={len(costs):6d}  p50 {p50 * 1e6:6.2f} µs  p99 {p99 * 1e6:6.2f} µs  "
          f"max {worst * 1e6:7.1f} µs")


def main() -> int:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    settings = TelemetrySettings(listen=(endpoint,))
    publisher = TelemetryPublisher(settings, lambda: {"frames_in": 0})

    report_cost("no subscriber, 50 Hz", caller_cost(publisher, 500, 0.02))
    report_cost("no subscriber, burst", caller_cost(publisher, 20000, 0.0))

    latencies: list[float] = []
    lock = threading.Lock()

    def on_sample(sample) -> None:
        now = time.time()
        record = schema.decode(sample.payload.to_bytes())
        with lock:
            latencies.append((record["phase"], now - record["unix_send"]))

    session = open_session("peer", [], [endpoint])
    subscriber = session.declare_subscriber(publisher.cycle_key, on_sample)
    while not publisher.has_subscribers():
        time.sleep(0.01)
    time.sleep(0.2)
    report_cost("in-process subscriber, 50 Hz", caller_cost(publisher, 500, 0.02, "paced"))
    dropped_before = publisher.stats()["dropped"]
    report_cost("in-process subscriber, burst", caller_cost(publisher, 20000, 0.0, "burst"))
    time.sleep(0.5)
    stats = publisher.stats()
    print(f"  burst: {stats['dropped'] - dropped_before} of 20000 dropped by the bounded queue "
          f"(size {stats['queue_size']}), {sum(p == 'burst' for p, _ in latencies)} delivered")
    paced = [lat for p, lat in latencies if p == "paced"]
    p50, p99, worst = percentiles(paced)
    print(f"latency publish_cycle -> subscriber (same process, 50 Hz)  n={len(paced)}  p50 {p50 * 1e3:.3f} ms  "
          f"p99 {p99 * 1e3:.3f} ms  max {worst * 1e3:.3f} ms")
    subscriber.undeclare()
    session.close()

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.jsonl"
        proc = subprocess.Popen([sys.executable, "-m", "dbw_gateway.tools.record", "-o", str(out), "--key", "cycle",
                                 "--connect", endpoint, "--count", "500"], cwd=REPO,
                                stderr=subprocess.PIPE, text=True)
        while not publisher.has_subscribers():
            time.sleep(0.01)
        time.sleep(0.2)
        caller_cost(publisher, 500, 0.02, "process")
        proc.communicate(timeout=30)
        rows = [json.loads(line) for line in out.read_text().splitlines()]
        cross = [r["recv_unix"] - r["unix_send"] for r in rows]
    p50, p99, worst = percentiles(cross)
    print(f"latency publish_cycle -> `record` process (50 Hz)        n={len(cross)}  p50 {p50 * 1e3:.3f} ms  "
          f"p99 {p99 * 1e3:.3f} ms  max {worst * 1e3:.3f} ms")
    print(f"  mean {statistics.fmean(cross) * 1e3:.3f} ms")
    publisher.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
