"""Planner frame in → compensated frame out, under load, beside a bare relay, lever by lever.

Budget (issue 13): p99 ≤ 1 ms while two competing CPU-bound processes run at normal priority, on the
in-process virtual bus and through python-can-remote (the real `dbw-gateway run` process), and p50
≤ 1.5 × a bare relay (tests/bench/relay.py: the same two receive threads, no decode, no model, no
telemetry) measured in the same run. The shipped model and config; Zenoh telemetry on.

One sample: the ECU sends a SteeringReport (so the core has fresh reports), the forwarded copy is
drained on the planner side, then the planner sends a SteeringCmd and the time to its compensated
copy arriving at the ECU is taken (perf_counter, the meter's own thread). Gateway and relay are
measured in alternating blocks of every variant, round after round, so drift of the shared machine
falls on all of them alike; each lever's effect is a ratio of two variants of the same run.

1. in-process (python-can virtual): the levers are applied to the whole process (gateway, relay and
   the meter alike: they share one interpreter), the ratio gateway / relay is ours alone.
2. python-can-remote: one daemon process per lever variant (DBW_GATEWAY_REALTIME, gateway/realtime.py)
   and a relay process with the interpreter's defaults and one with SCHED_FIFO, each on its own pair
   of can_remote servers. The servers and the meter stand for the kernel's CAN stack and the other
   ECUs: they run SCHED_FIFO above the gateway where the system allows it (said in the output), so
   the figure is the gateway's and not the meter's; a last pass puts them back at normal priority.
Also: the garbage collector's collections and pauses during the in-process gateway blocks.
Run: python tests/bench/bench_latency.py [--json PATH] [--quick]   (from the repository root)
"""

from __future__ import annotations

import contextlib
import gc
import os
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import can
import numpy as np
import yaml

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from dbw_gateway.config import load_config  # noqa: E402
from dbw_gateway.loop import build_gateway  # noqa: E402
from dbw_gateway.realtime import GIL_SWITCH_INTERVAL_S, RealtimeSettings, apply  # noqa: E402
from dbw_gateway.telemetry.publisher import TelemetryPublisher  # noqa: E402
from dbw_gateway.telemetry.settings import TelemetrySettings  # noqa: E402
from tests.bench.common import (  # noqa: E402
    CpuHogs,
    Results,
    arguments,
    child_pythonpath,
    gateway_build,
    load_line,
    pct,
    us,
)
from tests.bench.relay import BareRelay  # noqa: E402
from tests.support_daemon import NotifyListener, RemoteCanServer, wait_until  # noqa: E402

SHIPPED_CONFIG = REPO / "config" / "gateway.yaml"
CPYTHON_SWITCH_INTERVAL_S = 0.005
METER_PRIORITY = 45              # the bus stand-ins and the meter: above the gateway's fifo:40
BUDGET_P99_US = 1000.0
BUDGET_RATIO_P50 = 1.5
PACE_S = 0.002                   # between samples: the gateway idles as between 50 Hz commands
# Before each block, untimed: the core's delay line restarts after a pause longer than the report
# staleness (another path's block) and fills at one tap per model period (8 x 50 ms); without this
# the first 0.35 s of a block would be pass-through, no prediction, and flatter the figure.
WARM_S = 0.5
REPORT = {"CMD": 10.0, "TMODE": 0, "TORQUE": 0.5, "ENABLED": 1, "OVERRIDE": 0, "FLTPWR": 0, "FLTWDC": 0,
          "FLTBUS1": 0, "FLTBUS2": 0, "FLTCAL": 0, "TMOUT": 0, "SPEED": 30.0, "ANGLE": 9.5}
COMMAND = {"EN": 1, "CLEAR": 0, "IGNORE": 0, "QUIET": 0, "CMD_TYPE": 0, "SVEL": 0, "SCMD": 10.0}

# In-process variants: the process-wide levers, cumulative.
INPROC = {
    "defaults": RealtimeSettings(switch_interval_s=CPYTHON_SWITCH_INTERVAL_S, gc_freeze=False),
    "switch": RealtimeSettings(switch_interval_s=GIL_SWITCH_INTERVAL_S, gc_freeze=False),
    "switch+freeze": RealtimeSettings(),
    "switch+freeze+fifo": RealtimeSettings(policy="fifo", priority=40),
}
# Daemon variants (DBW_GATEWAY_REALTIME) and the relay processes they are compared with.
DAEMON = {
    "defaults": "switch_ms=5 gc_freeze=off",
    "switch": "gc_freeze=off",
    "switch+freeze": "",
    "switch+freeze+nice-5": "nice=-5",
    "switch+freeze+fifo": "sched=fifo:40",
    "switch+freeze+fifo+cpu1": "sched=fifo:40 cpus=1",
}
RELAY = {"relay": "switch_ms=5 gc_freeze=off", "relay+fifo": "sched=fifo:40"}
RELAY_FOR = {name: ("relay+fifo" if "fifo" in name else "relay") for name in DAEMON}
# The build this process imports (and its daemons inherit): its name and the tag its figures' keys carry.
BUILD, TAG = gateway_build()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def shipped_config(tmp: Path, buses: dict, name: str) -> Path:
    """config/gateway.yaml as shipped, on the given buses, telemetry on a free loopback port."""
    data = yaml.safe_load(SHIPPED_CONFIG.read_text())
    data["dbc"] = str((SHIPPED_CONFIG.parent / data["dbc"]).resolve())
    data["model"]["path"] = str((SHIPPED_CONFIG.parent / data["model"]["path"]).resolve())
    data["buses"] = buses
    data["telemetry"]["listen"] = [f"tcp/127.0.0.1:{free_port()}"]
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def frames(db) -> tuple[can.Message, list[can.Message]]:
    cmd, rep = db.get_message_by_name("SteeringCmd"), db.get_message_by_name("SteeringReport")
    report = can.Message(arbitration_id=rep.frame_id, is_extended_id=False, data=rep.encode(REPORT))
    commands = [can.Message(arbitration_id=cmd.frame_id, is_extended_id=False,
                            data=cmd.encode({**COMMAND, "COUNT": k})) for k in range(256)]
    return report, commands


class Path2:
    """One planner→ECU path to measure: the meter's two bus ends and who forwards between them."""

    def __init__(self, name: str, planner: can.BusABC, ecu: can.BusABC, report: can.Message,
                 commands: list[can.Message]):
        self.name, self.planner, self.ecu = name, planner, ecu
        self.report, self.commands = report, commands
        self.samples: list[float] = []
        self.misses = 0
        self.k = 0
        self.untimed = 0

    def block(self, n: int) -> None:
        self.run(int(WARM_S / (PACE_S + 0.001)), timed=False)
        self.run(n, timed=True)

    def run(self, n: int, timed: bool) -> None:
        command_id = self.commands[0].arbitration_id
        for _ in range(n):
            self.ecu.send(self.report)
            time.sleep(0.0005)
            while self.planner.recv(0) is not None:   # the forwarded report
                pass
            t0 = time.perf_counter()
            self.planner.send(self.commands[self.k % 256])
            self.k += 1
            self.untimed += not timed
            msg = self.ecu.recv(0.5)
            while msg is not None and msg.arbitration_id != command_id:
                msg = self.ecu.recv(0.5)
            t1 = time.perf_counter()
            if not timed:
                pass
            elif msg is None:
                self.misses += 1
            else:
                self.samples.append(t1 - t0)
            time.sleep(PACE_S)

    def us(self) -> np.ndarray:
        return us(self.samples, 1e6)


class GcPauses:
    """Collections and their pauses, by generation, while enabled (gc.callbacks)."""

    def __init__(self) -> None:
        self.on = False
        self.pauses: dict[int, list[float]] = {0: [], 1: [], 2: []}
        self._t0 = 0.0
        gc.callbacks.append(self._callback)

    def _callback(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter()
        elif self.on:
            self.pauses[info["generation"]].append(time.perf_counter() - self._t0)

    def close(self) -> None:
        gc.callbacks.remove(self._callback)


def set_process_levers(settings: RealtimeSettings) -> None:
    """In-process variant switch: undo the previous variant's levers, apply this one's."""
    gc.unfreeze()
    with contextlib.suppress(PermissionError, OSError):
        param = os.sched_param(0)
        for tid in os.listdir("/proc/self/task"):
            with contextlib.suppress(ProcessLookupError):
                os.sched_setscheduler(int(tid), os.SCHED_OTHER, param)
    apply(settings)


def full_collection_us(repeats: int = 5) -> float:
    """Median wall time of one gc.collect() (a full collection) as the process stands."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        gc.collect()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) * 1e6


def inprocess(tmp: Path, n: int, rounds: int, results: Results) -> None:
    tag = uuid.uuid4().hex[:8]
    cfg = load_config(shipped_config(tmp, {"planner": {"interface": "virtual", "channel": f"p-{tag}"},
                                           "vehicle": {"interface": "virtual", "channel": f"v-{tag}"}}, "inproc"))
    report, commands = frames(cfg.database)
    pairs = {side: (can.Bus(interface="virtual", channel=f"{side}-p-{tag}"),
                    can.Bus(interface="virtual", channel=f"{side}-v-{tag}"),
                    can.Bus(interface="virtual", channel=f"{side}-p-{tag}"),
                    can.Bus(interface="virtual", channel=f"{side}-v-{tag}"))
             for side in ("gateway", "no-telemetry", "relay")}
    telemetry = TelemetryPublisher(TelemetrySettings(vehicle_id="bench", listen=cfg.telemetry.listen))
    loop = build_gateway(cfg, *pairs["gateway"][:2], telemetry=telemetry)
    quiet = build_gateway(cfg, *pairs["no-telemetry"][:2])
    relay = BareRelay(*pairs["relay"][:2])
    for forwarder in (loop, quiet, relay):
        forwarder.start()
    pauses = GcPauses()
    sides = ("gateway", "relay", "no-telemetry")
    paths = {(v, side): Path2(side, *pairs[side][2:], report, commands) for v in INPROC for side in sides}
    gc_by_variant: dict[str, dict[int, list[float]]] = {v: {0: [], 1: [], 2: []} for v in INPROC}
    cycles_by_variant = dict.fromkeys(INPROC, 0)
    gc.unfreeze()
    full_unfrozen = full_collection_us()
    gc.freeze()
    full_frozen = full_collection_us()
    gc.unfreeze()
    blocks0, cycles0 = sys.getallocatedblocks(), loop.counters["core"]["cycles"]
    try:
        with CpuHogs(2):
            for _ in range(rounds):
                for variant, settings in INPROC.items():
                    set_process_levers(settings)
                    for side in sides:
                        pauses.pauses = {0: [], 1: [], 2: []}
                        pauses.on = side == "gateway"
                        paths[(variant, side)].block(n // rounds)
                        pauses.on = False
                        if side == "gateway":
                            cycles_by_variant[variant] += n // rounds
                            for g in (0, 1, 2):
                                gc_by_variant[variant][g] += pauses.pauses[g]
        set_process_levers(RealtimeSettings(switch_interval_s=CPYTHON_SWITCH_INTERVAL_S, gc_freeze=False))
        core = loop.counters["core"]
        growth = (sys.getallocatedblocks() - blocks0) / max(1, core["cycles"] - cycles0)
    finally:
        pauses.close()
        for forwarder in (loop, quiet, relay):
            forwarder.close()
        telemetry.close()
        for pair in pairs.values():
            for b in pair:
                b.shutdown()
    print(f"in-process virtual bus, 2 CPU hogs, {n} samples per variant and side; core: "
          f"{core['compensated']} of {core['cycles']} commands compensated; the untimed warm-ups were "
          f"{sum(paths[(v, 'gateway')].untimed for v in INPROC)}")
    report_variants("inproc", [(v, paths[(v, "gateway")], paths[(v, "relay")]) for v in INPROC], results)
    print("  the same gateway without the Zenoh publisher (what the telemetry thread costs the path):")
    report_variants("inproc.no_telemetry", [(v, paths[(v, "no-telemetry")], paths[(v, "relay")]) for v in INPROC],
                    results, in_table=())
    print(f"  a full collection (gc.collect) in this process: {full_unfrozen:.0f} µs; after gc.freeze(): "
          f"{full_frozen:.0f} µs; allocated blocks grew {growth:.2f} per command over the run")
    results.add(f"inproc{TAG}.gc.full_collection", "full gc.collect() in a gateway process", full_unfrozen, "µs")
    results.add(f"inproc{TAG}.gc.full_collection_frozen", "full gc.collect() after gc.freeze()", full_frozen, "µs")
    print("  garbage collector during the gateway blocks (collections per 1000 commands; longest pause):")
    for variant, by_gen in gc_by_variant.items():
        per_k = {g: 1000 * len(p) / max(1, cycles_by_variant[variant]) for g, p in by_gen.items()}
        worst = {g: (max(p) * 1e6 if p else 0.0) for g, p in by_gen.items()}
        print(f"    {variant:<24} gen0 {per_k[0]:6.1f} ({worst[0]:6.0f} µs)  gen1 {per_k[1]:5.2f} "
              f"({worst[1]:6.0f} µs)  gen2 {per_k[2]:5.2f} ({worst[2]:7.0f} µs)")


# The rows of `make bench`'s table; every other variant is in the JSON and in this script's lines.
IN_TABLE = ("switch+freeze", "switch+freeze+fifo")


def report_variants(prefix: str, rows: list[tuple[str, Path2, Path2]], results: Results,
                    in_table: tuple[str, ...] = IN_TABLE) -> None:
    """One line and four figures per (variant, gateway path, relay path); lever effects vs the first row.

    Keys carry the build (`.compiled` after the place) so `make bench` can time both builds side by side."""
    base = rows[0][1].us()
    for variant, gw, rl in rows:
        g, r = gw.us(), rl.us()
        ratio = pct(g, 50) / pct(r, 50)
        print(f"  {variant:<26} gateway p50 {pct(g, 50):6.0f} µs p99 {pct(g, 99):6.0f} µs max {g.max():7.0f} µs"
              f" | {rl.name:<10} p50 {pct(r, 50):6.0f} µs p99 {pct(r, 99):6.0f} µs | p50 ratio {ratio:4.2f}"
              f" | vs {rows[0][0]}: p50 x{pct(g, 50) / pct(base, 50):4.2f} p99 x{pct(g, 99) / pct(base, 99):4.2f}"
              + (f"  ({gw.misses} lost)" if gw.misses else ""))
        key, where = f"{prefix}{TAG}.{variant}", f"{PLACES.get(prefix, prefix)}, {BUILD}"
        shown = variant in in_table
        results.add(f"{key}.p50", f"frame in → out, {where}, {variant}, p50", pct(g, 50), "µs",
                    floor=f"{key}.relay.p50", max_x_floor=BUDGET_RATIO_P50, table=shown)
        results.add(f"{key}.p99", f"frame in → out, {where}, {variant}, p99", pct(g, 99), "µs",
                    budget=BUDGET_P99_US, floor=f"{key}.relay.p99", table=shown)
        results.add(f"{key}.relay.p50", f"bare relay ({rl.name}), {where}, p50", pct(r, 50), "µs", table=False)
        results.add(f"{key}.relay.p99", f"bare relay ({rl.name}), {where}, p99", pct(r, 99), "µs", table=False)


PLACES = {"inproc": "in-process", "inproc.no_telemetry": "in-process, no telemetry", "remote": "remote daemon",
          "remote.bus_normal": "remote daemon, bus at normal prio"}


def set_scheduling(pid: int, fifo: bool) -> bool:
    """All threads of `pid` to SCHED_FIFO METER_PRIORITY or back to SCHED_OTHER; False if refused."""
    policy, param = (os.SCHED_FIFO, os.sched_param(METER_PRIORITY)) if fifo else (os.SCHED_OTHER, os.sched_param(0))
    try:
        for tid in os.listdir(f"/proc/{pid}/task"):
            with contextlib.suppress(ProcessLookupError):
                os.sched_setscheduler(int(tid), policy, param)
        return True
    except (PermissionError, OSError):
        return False


def remote(tmp: Path, n: int, rounds: int, results: Results) -> None:
    """The real daemon per lever variant and the relay processes, over python-can-remote."""
    servers: list[RemoteCanServer] = []
    procs: dict[str, subprocess.Popen] = {}
    notifies: dict[str, NotifyListener] = {}
    clients: list[can.BusABC] = []
    paths: dict[tuple[str, str], Path2] = {}
    cfg = load_config(SHIPPED_CONFIG)
    report, commands = frames(cfg.database)
    try:
        for name in [*DAEMON, *RELAY]:
            pair = (RemoteCanServer(tmp), RemoteCanServer(tmp))
            servers.extend(pair)
            env = {**os.environ, "PYTHONPATH": child_pythonpath(), "DBW_GATEWAY_REALTIME": DAEMON.get(name, RELAY.get(name, ""))}
            log = open(tmp / f"{name}.log", "w")  # noqa: SIM115 - the child owns it
            if name in DAEMON:
                notify = NotifyListener()
                notifies[name] = notify
                config = shipped_config(tmp, {"planner": {"interface": "remote", "channel": pair[0].url},
                                              "vehicle": {"interface": "remote", "channel": pair[1].url}}, name)
                procs[name] = subprocess.Popen([sys.executable, "-m", "dbw_gateway.cli", "-v", "run", "--config",
                                                str(config)], stdout=log, stderr=subprocess.STDOUT, cwd=REPO,
                                               env={**env, "NOTIFY_SOCKET": notify.address})
            else:
                procs[name] = subprocess.Popen([sys.executable, str(REPO / "tests" / "bench" / "relay.py"),
                                                pair[0].url, pair[1].url], stdout=log, stderr=subprocess.STDOUT,
                                               cwd=REPO, env=env)
            log.close()
            planner, ecu = pair[0].bus(), pair[1].bus()
            clients += [planner, ecu]
            side = "gateway" if name in DAEMON else "relay"
            paths[(name, side)] = Path2(name, planner, ecu, report, commands)
        for name, notify in notifies.items():
            wait_until(lambda notify=notify: notify.count("READY", "1"), 60.0, f"READY=1 from {name}")
        for name in RELAY:
            wait_until(lambda name=name: "READY" in (tmp / f"{name}.log").read_text(), 30.0, f"{name} READY")
        # The bus stand-ins and the meter above everything else, so the figure is the gateway's.
        elevated = all(set_scheduling(s.proc.pid, True) for s in servers) and set_scheduling(os.getpid(), True)
        order = [(name, "gateway") for name in DAEMON] + [(name, "relay") for name in RELAY]
        with CpuHogs(2):
            for _ in range(rounds):
                for key in order:
                    paths[key].block(n // rounds)
            print(f"python-can-remote, real daemon processes, 2 CPU hogs, {n} samples each; can_remote servers "
                  f"and meter {'SCHED_FIFO ' + str(METER_PRIORITY) if elevated else 'at normal priority (refused)'}")
            report_variants("remote", [(v, paths[(v, "gateway")], paths[(RELAY_FOR[v], "relay")]) for v in DAEMON],
                            results)
            if elevated:   # the honest pairing: nothing prioritised but what the gateway asks for itself
                for s in servers:
                    set_scheduling(s.proc.pid, False)
                set_scheduling(os.getpid(), False)
                again = {k: Path2(k[0], paths[k].planner, paths[k].ecu, report, commands)
                         for k in [("switch+freeze", "gateway"), ("relay", "relay"),
                                   ("switch+freeze+fifo", "gateway"), ("relay+fifo", "relay")]}
                for _ in range(rounds):
                    for path in again.values():
                        path.block(n // rounds)
                print("  again with the can_remote servers and the meter at normal priority:")
                report_variants("remote.bus_normal", [
                    ("switch+freeze", again[("switch+freeze", "gateway")], again[("relay", "relay")]),
                    ("switch+freeze+fifo", again[("switch+freeze+fifo", "gateway")], again[("relay+fifo", "relay")]),
                ], results)
        statuses = {name: [m.get("STATUS", "") for m in notify.messages if "STATUS" in m][-1:]
                    for name, notify in notifies.items()}
        warmups = paths[("switch+freeze", "gateway")].untimed + again[("switch+freeze", "gateway")].untimed \
            if elevated else paths[("switch+freeze", "gateway")].untimed
        print(f"  daemon status at the end: {statuses['switch+freeze']}; of its commands {warmups} were untimed "
              f"warm-ups (the delay line refills after each pause)")
        for name in DAEMON:   # the daemons must run the build the figures are labelled with
            text = (tmp / f"{name}.log").read_text()
            if f"control cycle {BUILD}" not in text:
                raise SystemExit(f"bench_latency: daemon {name} did not run the {BUILD} build (its log: {tmp / name}.log)")
            log_lines = [line.strip() for line in text.splitlines() if "realtime:" in line]
            print(f"  {name}: " + "; ".join(line.split("realtime: ", 1)[1] for line in log_lines))
    finally:
        set_scheduling(os.getpid(), False)
        for bus in clients:
            with contextlib.suppress(Exception):
                bus.shutdown()
        for proc in procs.values():
            proc.terminate()
        for proc in procs.values():
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for notify in notifies.values():
            notify.close()
        for s in servers:
            s.stop()


def main() -> int:
    args = arguments(__doc__)
    n, rounds = (300, 3) if args.quick else (1000, 5)
    results = Results("bench_latency" + TAG.replace(".", "_"))
    print(f"{load_line()}; build: {BUILD} (the daemon processes import the same build)")
    with tempfile.TemporaryDirectory() as d:
        inprocess(Path(d), n, rounds, results)
        print(load_line())
        remote(Path(d), n, rounds, results)
    print(load_line())
    results.write(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
