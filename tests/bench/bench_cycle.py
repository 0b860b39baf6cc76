"""Per-cycle compute of the control path: decode → features → ONNX → compensator → gate → encode.

Budget (DESIGN.md): p50 ≤ 25 µs, p99 ≤ 100 µs. A real (8, 6) tanh MLP built with tests/onnx_models.py,
24 and 30 inputs, a real cantools DBC, no bus (bus I/O is the loop's, measured elsewhere).
Run: python tests/bench/bench_cycle.py   (from the repository root)
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import cantools
import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from gateway.codec import RoleCodec  # noqa: E402
from gateway.compensator import PiPdCompensator  # noqa: E402
from gateway.config import load_config  # noqa: E402
from gateway.core import GatewayCore  # noqa: E402
from gateway.predictor import load_predictor  # noqa: E402
from gateway.safety import SafetyLimits  # noqa: E402
from tests.onnx_models import make_metadata, write_mlp_model  # noqa: E402

DEG = math.pi / 180.0
T = 0.05
CYCLES = 20000
WARMUP = 500
ROLES = {
    "command_in": ("SteeringCmd", "SCMD"), "command_out": ("SteeringCmd", "SCMD"),
    "measured_angle": ("SteeringReport", "ANGLE"), "torque": ("SteeringReport", "TORQUE"),
    "speed": ("SteeringReport", "SPEED"), "override": ("SteeringReport", "OVERRIDE"),
    "ecu_enabled": ("SteeringReport", "ENABLED"), "yaw_rate": ("GyroReport", "GYRO_YAW"),
}


def percentiles(ns: np.ndarray) -> str:
    us = ns / 1000.0
    return (f"p50 {np.percentile(us, 50):6.1f} µs  p99 {np.percentile(us, 99):6.1f} µs  "
            f"max {us.max():7.1f} µs")


def bench(features: tuple[str, ...], taps: int, tmp: Path) -> None:
    db = cantools.database.load_file(str(REPO / "dbc" / "dbw_steering.dbc"), strict=True)
    codec = RoleCodec(db, ROLES)
    meta = make_metadata(features=features, taps=taps, input_min=(-50.0,) * len(features),
                         input_max=(50.0,) * len(features))
    path, _ = write_mlp_model(tmp / f"bench_{taps}x{len(features)}.onnx", meta, scale=0.05)
    predictor, _ = load_predictor(path)
    limits = SafetyLimits(60 * DEG, 400 * DEG, 470 * DEG, 5.0, 0.1)
    shipped = load_config(REPO / "config" / "gateway.yaml", validate_model=False).compensator
    core = GatewayCore(roles=codec.roles, predictor=predictor,
                       compensator=PiPdCompensator(0.4, 0.5, 0.05, T, 2 * DEG), limits=limits,
                       period_s=T, wheelbase_m=2.85, steer_ratio=14.8,
                       gain_schedule_m_s=shipped.gain_schedule_m_s,                 # the shipped schedule
                       gain_schedule_accel_m_s2=shipped.gain_schedule_accel_m_s2)
    cmd_msg = db.get_message_by_name("SteeringCmd")
    rep_msg = db.get_message_by_name("SteeringReport")
    n = WARMUP + CYCLES
    # Pre-encode the frames (the planner's and the ECU's work, not ours): a slow sine steer at 30 km/h.
    cmd_frames, rep_frames = [], []
    for k in range(n):
        u2_deg = 30.0 * math.sin(2 * math.pi * 0.2 * k * T)
        cmd_frames.append(cmd_msg.encode({"SCMD": round(u2_deg, 1), "EN": 1, "CLEAR": 0, "IGNORE": 0,
                                          "QUIET": 0, "CMD_TYPE": 0, "SVEL": 0, "COUNT": k % 256}))
        rep_frames.append(rep_msg.encode({
            "ANGLE": round(u2_deg * 0.95, 1), "CMD": round(u2_deg, 1), "TMODE": 0, "SPEED": 30.0,
            "TORQUE": 0.5, "ENABLED": 1, "OVERRIDE": 0, "FLTPWR": 0, "FLTWDC": 0, "FLTBUS1": 0,
            "FLTBUS2": 0, "FLTCAL": 0, "TMOUT": 0}))
    gyro = db.get_message_by_name("GyroReport").encode({"GYRO_ROLL": 0.0, "GYRO_YAW": 0.02})
    core.on_report(codec.decode_report(0x06C, gyro), 0.0)

    total = np.empty(CYCLES, dtype=np.int64)
    command_only = np.empty(CYCLES, dtype=np.int64)
    predict = np.empty(CYCLES, dtype=np.int64)
    modes: Counter[str] = Counter()
    clock = time.perf_counter_ns
    for k in range(n):
        now = k * T
        core.on_report(codec.decode_report(0x06C, gyro), now)      # keep the gyro fresh (not timed)
        t0 = clock()
        core.on_report(codec.decode_report(0x065, rep_frames[k]), now)
        t1 = clock()
        command = codec.decode_command(cmd_frames[k])
        result = core.on_command(command.u2, command.enabled, now)
        codec.encode_command(result.u, command)
        t2 = clock()
        if k >= WARMUP:
            i = k - WARMUP
            total[i] = t2 - t0
            command_only[i] = t2 - t1
            modes[result.mode or result.reason] += 1
    # The same work again, timed as this thread's CPU time over the whole run: on a shared machine
    # this excludes the time other processes hold the CPU, which wall-clock percentiles include.
    core.set_predictor(predictor)
    thread_clock = time.thread_time_ns
    t_start = thread_clock()
    for k in range(n):
        now = (n + k) * T
        core.on_report(codec.decode_report(0x06C, gyro), now)
        core.on_report(codec.decode_report(0x065, rep_frames[k]), now)
        command = codec.decode_command(cmd_frames[k])
        result = core.on_command(command.u2, command.enabled, now)
        codec.encode_command(result.u, command)
    cpu_per_cycle_us = (thread_clock() - t_start) / n / 1000.0
    x = core.buffer.vector.copy()
    for i in range(CYCLES):
        t0 = clock()
        predictor.predict(x)
        predict[i] = clock() - t0

    print(f"model: (8, 6) tanh MLP, {meta.input_width} inputs ({taps} taps x {len(features)} features), "
          f"{CYCLES} cycles")
    print(f"  report decode + command cycle : {percentiles(total)}")
    print(f"  command cycle only            : {percentiles(command_only)}")
    print(f"  of which ONNX predict         : {percentiles(predict)}")
    print(f"  CPU time per cycle (2 report decodes + command cycle), mean: {cpu_per_cycle_us:.1f} µs")
    print(f"  modes: {dict(modes)}")


def main() -> int:
    load = os.getloadavg()
    print(f"cores: {os.cpu_count()}, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} "
          f"(wall-clock percentiles grow with the load; budget p50 <= 25 µs, p99 <= 100 µs)")
    with tempfile.TemporaryDirectory() as tmp:
        bench(("command_in", "measured_angle", "speed"), 8, Path(tmp))
        bench(("command_in", "measured_angle", "speed", "torque", "error_in"), 6, Path(tmp))
    return 0


if __name__ == "__main__":
    sys.exit(main())
