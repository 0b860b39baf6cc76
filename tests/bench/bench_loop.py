"""The loop's bus I/O: lockstep latency, bridge throughput, CPU at nominal traffic.

Budgets (the control-path budgets): bridge forwarding with zero loss ≥ 8,000 frames/s; CPU at nominal
traffic (50 Hz commands + 200 Hz reports) ≤ 10 % of one core. Frame in → frame out through the
receive threads, under load and beside a bare relay, is bench_latency.py's.

1. lockstep: send + `poll()` + receive in one thread (the simulator's path), no thread wake-up.
2. bridge: N non-command frames blasted on the planner side (and, both ways, the vehicle side talking
   as fast as it can until all N have come through), every frame received on the other side, in order;
   frames/s = frames received / (first send → last receive); frames lost is its own figure (budget 0).
3. CPU: 50 Hz command + 4 × 50 Hz reports for DURATION_S with the real Zenoh publisher attached;
   CPU time of the gateway's threads (receive threads + telemetry sender, per-thread clocks) and of
   the whole process (which also runs the scripted planner/ECU), as % of one core.
Run: python tests/bench/bench_loop.py [--json PATH] [--quick]   (from the repository root)
"""

from __future__ import annotations

import contextlib
import os
import socket
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import can
import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from dbw_gateway.config import load_config  # noqa: E402
from dbw_gateway.loop import build_gateway  # noqa: E402
from dbw_gateway.realtime import RealtimeSettings, apply  # noqa: E402
from dbw_gateway.telemetry.publisher import TelemetryPublisher  # noqa: E402
from tests.bench.common import Results, arguments, load_line  # noqa: E402
from tests.support_config import config_data, error_model, write_config  # noqa: E402

SHIPPED_MODEL = REPO / "models" / "tdnn_default.onnx"
LATENCY_CYCLES = 3000
BRIDGE_FRAMES = 40000
DURATION_S = 10.0
REPORT = {"CMD": 0.0, "TMODE": 0, "TORQUE": 0.5, "ENABLED": 1, "OVERRIDE": 0, "FLTPWR": 0, "FLTWDC": 0,
          "FLTBUS1": 0, "FLTBUS2": 0, "FLTCAL": 0, "TMOUT": 0, "SPEED": 36.0, "ANGLE": 5.0}
COMMAND = {"EN": 1, "CLEAR": 0, "IGNORE": 0, "QUIET": 0, "CMD_TYPE": 0, "SVEL": 0, "SCMD": 10.0}


def us(values) -> str:
    a = np.asarray(values) * 1e6
    return f"p50 {np.percentile(a, 50):7.1f} µs  p99 {np.percentile(a, 99):7.1f} µs  max {a.max():8.1f} µs"


class Sink:
    """Keeps the loop's latency_s and hands the record on to the real Zenoh publisher."""

    def __init__(self, publisher=None) -> None:
        self.latency: list[float] = []
        self.publisher = publisher

    def publish_cycle(self, record: dict) -> None:
        self.latency.append(record["latency_s"])
        if self.publisher is not None:
            self.publisher.publish_cycle(record)

    def close(self) -> None:
        if self.publisher is not None:
            self.publisher.close()


def publisher(status_provider=None) -> TelemetryPublisher:
    from dbw_gateway.telemetry.settings import TelemetrySettings
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    settings = TelemetrySettings(vehicle_id="bench", listen=(f"tcp/127.0.0.1:{port}",))
    return TelemetryPublisher(settings, status_provider=status_provider)


def rig(tmp: Path, model: Path):
    tag = uuid.uuid4().hex[:8]
    data = config_data(model, planner_channel=f"p-{tag}", vehicle_channel=f"v-{tag}")
    cfg = load_config(write_config(tmp / f"gw-{tag}.yaml", data))
    buses = [can.Bus(interface="virtual", channel=f"{side}-{tag}") for side in ("p", "v", "p", "v")]
    return cfg, buses


def frames(cfg):
    db = cfg.database
    cmd, rep = db.get_message_by_name("SteeringCmd"), db.get_message_by_name("SteeringReport")
    report = can.Message(arbitration_id=0x065, is_extended_id=False, data=rep.encode(REPORT))
    commands = [can.Message(arbitration_id=0x064, is_extended_id=False, data=cmd.encode({**COMMAND, "COUNT": k}))
                for k in range(256)]
    others = [can.Message(arbitration_id=id_, is_extended_id=False, data=bytes(8)) for id_ in (0x06A, 0x06B, 0x06C)]
    return report, commands, others


def bench_lockstep(tmp: Path, model: Path) -> list[float]:
    cfg, (gp, gv, planner, ecu) = rig(tmp, model)
    report, commands, _ = frames(cfg)
    sink = Sink()
    t = [0.0]
    loop = build_gateway(cfg, gp, gv, telemetry=sink, clock=lambda: t[0])
    lock = []
    try:
        for k in range(LATENCY_CYCLES):
            t[0] += 0.05
            ecu.send(report)
            t0 = time.perf_counter()
            planner.send(commands[k % 256])
            loop.poll()
            msg = ecu.recv(0)
            lock.append(time.perf_counter() - t0)
            assert msg is not None
            while planner.recv(0) is not None:
                pass
    finally:
        for b in (gp, gv, planner, ecu):
            b.shutdown()
    print(f"latency, lockstep: send + poll() + recv           {us(lock[200:])}   "
          f"(compensated {loop.counters['core']['compensated']}/{LATENCY_CYCLES})")
    return lock[200:]


def bench_bridge(tmp: Path, model: Path, both_ways: bool) -> tuple[float, int, int]:
    """(frames/s forwarded, frames lost or out of order, frames the gateway refused as sent into a
    silent vehicle bus).

    The daemon's levers apply (switch interval, gc.freeze after the frames are built), as it runs.
    Both ways, the vehicle side keeps talking until every planner frame has come through, as a car's
    bus does while the planner talks: the gateway stops sending into a vehicle bus that talked and then
    went quiet for longer than the staleness limit, so a vehicle flood that ended first (or a sender
    thread of this process held off that long) would count that rule, not the forwarding.
    """
    cfg, (gp, gv, planner, ecu) = rig(tmp, model)
    loop = build_gateway(cfg, gp, gv)
    n = BRIDGE_FRAMES
    to_ecu = [can.Message(arbitration_id=0x300, is_extended_id=False, data=k.to_bytes(8, "little")) for k in range(n)]
    apply(RealtimeSettings())
    loop.start()
    got: dict[str, list[int]] = {"ecu": [], "planner": []}
    last = {"ecu": 0.0, "planner": 0.0}
    planner_done = threading.Event()
    vehicle_sent = [0]

    def reader(bus, name, expected) -> None:
        try:
            while len(got[name]) < expected():
                msg = bus.recv(2.0)
                if msg is None:     # 2 s without a frame: the rest is lost
                    return
                got[name].append(int.from_bytes(msg.data, "little"))
                last[name] = time.perf_counter()
        finally:
            if name == "ecu":       # all of the planner's frames through, or given up on: the vehicle stops
                planner_done.set()

    def vehicle_flood() -> None:
        k = 0
        while not planner_done.is_set():
            ecu.send(can.Message(arbitration_id=0x301, is_extended_id=False, data=k.to_bytes(8, "little")))
            k += 1
            vehicle_sent[0] = k

    readers = [threading.Thread(target=reader, args=(ecu, "ecu", lambda: n))]
    senders = [threading.Thread(target=lambda: [planner.send(m) for m in to_ecu])]
    if both_ways:
        senders.append(threading.Thread(target=vehicle_flood))
    t0 = time.perf_counter()
    for thread in readers + senders:
        thread.start()
    for thread in readers + senders:
        thread.join()
    if both_ways:   # the vehicle flood has stopped: everything it sent must reach the planner side
        reader(planner, "planner", lambda: vehicle_sent[0])
    refused = loop.counters["not_sent_bus_silent"]
    loop.close()
    for b in (gp, gv, planner, ecu):
        b.shutdown()
    total = len(got["ecu"]) + len(got["planner"])
    lost = (n - len(got["ecu"])) + (vehicle_sent[0] - len(got["planner"]))
    ordered = got["ecu"] == list(range(len(got["ecu"]))) and got["planner"] == list(range(len(got["planner"])))
    end = max(last.values())
    label = "both ways " if both_ways else "one way   "
    print(f"bridge {label}  {total / (end - t0):9.0f} frames/s forwarded   lost {lost}   in order {ordered}   "
          f"refused into a silent vehicle bus {refused}   (n={n} + {vehicle_sent[0]}, {end - t0:.2f} s)")
    return total / (end - t0), lost + (0 if ordered else total), refused


def thread_cpu(threads) -> float:
    total = 0.0
    for t in threads:
        with contextlib.suppress(OSError, TypeError):   # a thread that already ended
            total += time.clock_gettime(time.pthread_getcpuclockid(t.ident))
    return total


def bench_cpu(tmp: Path, model: Path) -> float:
    apply(RealtimeSettings())   # the daemon's default levers, as it runs
    cfg, (gp, gv, planner, ecu) = rig(tmp, model)
    report, commands, others = frames(cfg)
    loop = build_gateway(cfg, gp, gv)
    pub = publisher(loop.status)
    loop.telemetry = pub
    loop.start()
    stop = threading.Event()

    def drain(bus):
        while not stop.is_set():
            bus.recv(0.05)

    drains = [threading.Thread(target=drain, args=(b,)) for b in (planner, ecu)]
    for d in drains:
        d.start()
    time.sleep(0.5)
    gateway_threads = [*loop._threads, pub._thread]
    cpu0, proc0, t0 = thread_cpu(gateway_threads), time.process_time(), time.perf_counter()
    next_t = time.perf_counter()
    k = 0
    while time.perf_counter() - t0 < DURATION_S:
        ecu.send(report)
        for m in others:
            ecu.send(m)
        planner.send(commands[k % 256])
        k += 1
        next_t += 0.02   # 50 Hz
        time.sleep(max(0.0, next_t - time.perf_counter()))
    wall = time.perf_counter() - t0
    cpu1, proc1 = thread_cpu(gateway_threads), time.process_time()
    stop.set()
    for d in drains:
        d.join()
    counters = loop.counters
    loop.close()
    pub.close()
    for b in (gp, gv, planner, ecu):
        b.shutdown()
    print(f"cpu, nominal        gateway threads {100 * (cpu1 - cpu0) / wall:5.2f} % of one core   "
          f"whole process (incl. scripted planner/ECU) {100 * (proc1 - proc0) / wall:5.2f} %   "
          f"({k / wall:.0f} cmd/s, {4 * k / wall:.0f} reports/s, {wall:.1f} s, "
          f"sent {counters['frames_out']}, forwarded {counters['frames_forwarded']}, "
          f"telemetry published {pub.stats()['published']}, dropped {pub.stats()['dropped']})")
    return 100 * (cpu1 - cpu0) / wall


def process_cpu_s(pid: int) -> float:
    """utime + stime of a process from /proc (Linux), seconds."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_daemon_cpu(tmp: Path, model: Path) -> float:
    """The real `dbw-gateway run` process over python-can-remote (websocket framing included, so an
    upper bound for SocketCAN), Zenoh telemetry on, 50 Hz commands + 200 Hz reports."""
    import signal

    from tests.support_daemon import (
        NotifyListener,
        RemoteCanServer,
        gateway_config,
        start_gateway,
        wait_until,
    )
    planner_srv, vehicle_srv = RemoteCanServer(tmp), RemoteCanServer(tmp)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    notify = NotifyListener()
    proc = start_gateway(gateway_config(tmp, planner_srv, vehicle_srv, telemetry_port=port, model=model),
                         tmp / "daemon.log", {"NOTIFY_SOCKET": notify.address})
    planner, ecu = planner_srv.bus(), vehicle_srv.bus()
    try:
        wait_until(lambda: notify.count("READY", "1"), 30.0, "READY=1")
        cfg = load_config(tmp / "gw.yaml")
        report, commands, others = frames(cfg)
        stop = threading.Event()
        received = [0]

        def drain(bus):
            while not stop.is_set():
                if bus.recv(0.05) is not None:
                    received[0] += 1

        drains = [threading.Thread(target=drain, args=(b,)) for b in (planner, ecu)]
        for d in drains:
            d.start()
        time.sleep(0.5)
        cpu0, t0 = process_cpu_s(proc.pid), time.perf_counter()
        next_t, k = t0, 0
        while time.perf_counter() - t0 < DURATION_S:
            ecu.send(report)
            for m in others:
                ecu.send(m)
            planner.send(commands[k % 256])
            k += 1
            next_t += 0.02
            time.sleep(max(0.0, next_t - time.perf_counter()))
        wall = time.perf_counter() - t0
        cpu1 = process_cpu_s(proc.pid)
        stop.set()
        for d in drains:
            d.join()
        print(f"cpu, daemon process over python-can-remote {100 * (cpu1 - cpu0) / wall:5.2f} % of one core   "
              f"({k / wall:.0f} cmd/s, {4 * k / wall:.0f} reports/s, {wall:.1f} s, telemetry on; "
              f"{received[0]} frames came back)")
        proc.send_signal(signal.SIGTERM)
        proc.wait(15)
        return 100 * (cpu1 - cpu0) / wall
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for b in (planner, ecu):
            with contextlib.suppress(Exception):
                b.shutdown()
        notify.close()
        planner_srv.stop()
        vehicle_srv.stop()


def main() -> int:
    args = arguments(__doc__)
    global DURATION_S, BRIDGE_FRAMES
    if args.quick:
        DURATION_S, BRIDGE_FRAMES = 3.0, 10000
    results = Results("bench_loop")
    print(load_line())
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        model = error_model(tmp)
        print(f"model: linear 4x2 error model (lockstep, bridge) / the shipped {SHIPPED_MODEL.name} (cpu)")
        lock = np.asarray(bench_lockstep(tmp, model)) * 1e6
        results.add("lockstep.p50", "lockstep send + poll() + recv, p50", float(np.percentile(lock, 50)), "µs")
        for both in (False, True):
            fps, lost, refused = bench_bridge(tmp, model, both_ways=both)
            way = "both ways" if both else "one way"
            key = f"bridge.{way.replace(' ', '_')}"
            results.add(key, f"bridge forwarding, {way}", fps, "frames/s", budget=8000.0, at_least=True)
            results.add(f"{key}.lost", f"bridge forwarding, {way}: frames lost or out of order", lost, "frames",
                        budget=0.0, note=f"of which refused into a silent vehicle bus: {refused}")
        results.add("cpu.threads", "CPU at nominal traffic, gateway threads (in-process)",
                    bench_cpu(tmp, SHIPPED_MODEL), "% core", budget=10.0)
        results.add("cpu.daemon", "CPU at nominal traffic, daemon process over python-can-remote",
                    bench_daemon_cpu(tmp, SHIPPED_MODEL), "% core", budget=10.0)
    print(load_line())
    results.write(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
