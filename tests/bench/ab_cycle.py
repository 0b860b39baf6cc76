"""A/B of the per-cycle compute between two source trees, in one process, cycles interleaved.

Why in one process: absolute times drift on a shared machine by more than the change being
measured, and two processes run in turn see different loads. Here both trees' `gateway` packages are
loaded side by side (as `gw_a` and `gw_b`: every import inside the package is relative), each builds
its codec and core (or its whole `GatewayLoop` on virtual buses) from the same config, and the
cycles alternate A, B, B, A, ... on the same pre-encoded frames, so both see the same load. Each
cycle also checks that both trees computed the same command (the same frame at the ECU): a speed-up
that changed behaviour fails here.

Usage (from the repository root; the other tree e.g. `git worktree add /tmp/before <commit>`):
    python tests/bench/ab_cycle.py OTHER_TREE [--cycles N] [--loop]
prints p50 / p90 / p99 of this tree (B) and the other (A) and B/A. `--loop`: through
`GatewayLoop.handle` (frame rules, output checker, the output frame, the send) instead of the
compute calls alone.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.machinery
import importlib.util
import math
import os
import sys
import time
import types
import uuid
from pathlib import Path

import can
import numpy as np

REPO = Path(__file__).resolve().parents[2]
T = 0.05
WARMUP = 500


def map_data(tree: Path, name: str) -> None:
    """`name`.data.config, .dbc and .models (after `name`.data itself) onto the tree's own config/, dbc/ and models/, as
    pyproject's package-dir maps them for the installed package: gateway/resources.py finds the
    embedded config and DBC through them (the simulator's defaults)."""
    for folder in ("config", "dbc", "models"):
        full = f"{name}.data.{folder}"
        path = [str(tree / folder)]
        spec = importlib.machinery.ModuleSpec(full, importlib.machinery.NamespaceLoader(full, path, None),
                                              is_package=True)
        spec.submodule_search_locations = path
        sys.modules[full] = importlib.util.module_from_spec(spec)


def load_tree(tree: Path, name: str) -> types.ModuleType:
    """`tree`/gateway imported as package `name` (its modules import each other relatively)."""
    spec = importlib.util.spec_from_file_location(name, tree / "gateway" / "__init__.py",
                                                  submodule_search_locations=[str(tree / "gateway")])
    assert spec is not None and spec.loader is not None
    package = importlib.util.module_from_spec(spec)
    sys.modules[name] = package
    spec.loader.exec_module(package)
    importlib.import_module(f"{name}.data")
    map_data(tree, name)
    for module in ("config", "wiring", "loop"):
        importlib.import_module(f"{name}.{module}")
    return package


def frames(db, n: int) -> tuple[list[can.Message], list[can.Message], can.Message]:
    """bench_cycle's traffic: a slow sine steer at 30 km/h, reports and commands pre-encoded."""
    cmd, rep, gyro = (db.get_message_by_name(x) for x in ("SteeringCmd", "SteeringReport", "GyroReport"))

    def message(msg, values) -> can.Message:
        return can.Message(arbitration_id=msg.frame_id, is_extended_id=False, data=msg.encode(values))

    commands, reports = [], []
    for k in range(n):
        u2 = 30.0 * math.sin(2 * math.pi * 0.2 * k * T)
        commands.append(message(cmd, {"SCMD": round(u2, 1), "EN": 1, "CLEAR": 0, "IGNORE": 0, "QUIET": 0,
                                      "CMD_TYPE": 0, "SVEL": 0, "COUNT": k % 256}))
        reports.append(message(rep, {"ANGLE": round(u2 * 0.95, 1), "CMD": round(u2, 1), "TMODE": 0, "SPEED": 30.0,
                                     "TORQUE": 0.5, "ENABLED": 1, "OVERRIDE": 0, "FLTPWR": 0, "FLTWDC": 0,
                                     "FLTBUS1": 0, "FLTBUS2": 0, "FLTCAL": 0, "TMOUT": 0}))
    return commands, reports, message(gyro, {"GYRO_ROLL": 0.0, "GYRO_YAW": 0.02})


class ComputeRig:
    """The budgeted compute of bench_cycle.py: decode, core, encode (no frame rules, no bus)."""

    def __init__(self, package: types.ModuleType, config_path: Path):
        wiring = package.wiring.build_wiring(package.config.load_config(config_path))
        self.codec, self.core = wiring.codec, wiring.core

    def cycle(self, report: can.Message, command: can.Message, gyro: can.Message, now: float) -> tuple[int, bytes]:
        codec, core = self.codec, self.core
        core.on_report(codec.decode_report(gyro.arbitration_id, gyro.data), now)   # not timed
        t0 = time.perf_counter_ns()
        core.on_report(codec.decode_report(report.arbitration_id, report.data), now)
        decoded = codec.decode_command(command.data)
        result = core.on_command(decoded.u2, decoded.enabled, now, None)
        data = codec.encode_command(result.u, decoded)
        return time.perf_counter_ns() - t0, data

    def close(self) -> None:
        pass


class LoopRig:
    """The same frames through `GatewayLoop.handle`, the ECU side reading what it sends."""

    def __init__(self, package: types.ModuleType, config_path: Path, clock):
        tag = uuid.uuid4().hex[:8]
        self.planner, self.vehicle = (can.Bus(interface="virtual", channel=f"{s}-{tag}") for s in ("p", "v"))
        self.ecu = can.Bus(interface="virtual", channel=f"v-{tag}")
        config = package.config.load_config(config_path)
        self.loop = package.loop.build_gateway(config, self.planner, self.vehicle, clock=clock)
        self.command_id = config.database.get_message_by_name(config.roles["command_out"].message).frame_id

    def cycle(self, report: can.Message, command: can.Message, gyro: can.Message, now: float) -> tuple[int, bytes]:
        handle = self.loop.handle
        handle(gyro, False)                                                          # not timed
        t0 = time.perf_counter_ns()
        handle(report, False)
        handle(command, True)
        elapsed = time.perf_counter_ns() - t0
        sent = b""
        while (msg := self.ecu.recv(0.0)) is not None:
            if msg.arbitration_id == self.command_id:
                sent += bytes(msg.data)
        return elapsed, sent

    def close(self) -> None:
        self.loop.close()
        for bus in (self.planner, self.vehicle, self.ecu):
            bus.shutdown()


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("other", type=Path, help="the other source tree (A); this one is B")
    parser.add_argument("--cycles", type=int, default=20000)
    parser.add_argument("--loop", action="store_true", help="through GatewayLoop.handle")
    parser.add_argument("--config", type=Path, default=REPO / "config" / "gateway.yaml")
    args = parser.parse_args()
    packages = (load_tree(args.other.resolve(), "gw_a"), load_tree(REPO, "gw_b"))
    now = [0.0]
    rigs = [LoopRig(p, args.config, lambda: now[0]) if args.loop else ComputeRig(p, args.config) for p in packages]
    commands, reports, gyro = frames(packages[0].config.load_config(args.config).database, WARMUP + args.cycles)
    samples = np.zeros((2, args.cycles), dtype=np.int64)
    load_before = os.getloadavg()
    try:
        for k in range(WARMUP + args.cycles):
            now[0] = k * T
            sent = [b"", b""]
            for j in ((0, 1) if k % 2 == 0 else (1, 0)):
                elapsed, sent[j] = rigs[j].cycle(reports[k], commands[k], gyro, now[0])
                if k >= WARMUP:
                    samples[j, k - WARMUP] = elapsed
            if sent[0] != sent[1]:
                print(f"cycle {k}: the trees sent different frames: {sent[0].hex()} / {sent[1].hex()}")
                return 1
    finally:
        for rig in rigs:
            rig.close()
    a, b = samples / 1000.0
    what = "GatewayLoop.handle (report + command)" if args.loop else "compute cycle (report + command)"
    print(f"{what}, {args.config.name}, {args.cycles} cycles each, interleaved; same frame every cycle")
    print(f"A = {args.other}, B = {REPO}; load average {load_before[0]:.2f} before, {os.getloadavg()[0]:.2f} after")
    for q in (50, 90, 99):
        pa, pb = np.percentile(a, q), np.percentile(b, q)
        print(f"  p{q}: A {pa:8.2f} µs   B {pb:8.2f} µs   B/A {pb / pa:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
