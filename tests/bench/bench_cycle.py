"""Per-cycle compute of the control path, with the model and config that ship.

One cycle = a SteeringReport and a SteeringCmd: decode → delay line → ONNX → compensator → schedule →
gate → encode, called as the loop calls them but without bus I/O (the budgeted figure); the same two
frames through the loop's frame rules (`GatewayLoop.handle`, with the report's forwarding and the
send on a virtual bus nobody listens to, so no bus copy is made) is printed beside it. Rows:

1. shipped: config/gateway.yaml with models/tdnn_default.onnx, as `dbw-gateway run` builds them;
2. synthetic: the same config with a (8, 6) tanh MLP on 8 taps × 3 features (tests/onnx_models.py),
   the paper-sized network the earlier figures were quoted for.

For each: p50 / p99 of the whole cycle and of `predict` alone (the bound-input onnxruntime call),
and the floor: the same call on a 1-node graph (one MatMul of the same input width), i.e. what any
onnxruntime call costs from Python here. Budgets (issue 13): shipped predict p50 ≤ 5 µs, cycle
p50 ≤ 15 µs and p99 ≤ 50 µs on an idle machine; the older control-path budget, p50 ≤ 25 µs /
p99 ≤ 100 µs, for the synthetic row.
Run: python tests/bench/bench_cycle.py [--json PATH] [--quick]   (from the repository root)
"""

from __future__ import annotations

import gc
import math
import sys
import tempfile
import time
import uuid
from pathlib import Path

import can
import numpy as np
import onnx
import yaml
from onnx import TensorProto, helper, numpy_helper

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from dbw_gateway.config import load_config  # noqa: E402
from dbw_gateway.loop import build_gateway, build_wiring  # noqa: E402
from dbw_gateway.predictor import OnnxPredictor  # noqa: E402
from tests.bench.common import Results, arguments, gateway_build, load_line, pct, summary, us  # noqa: E402
from tests.onnx_models import make_metadata, write_mlp_model  # noqa: E402

SHIPPED_CONFIG = REPO / "config" / "gateway.yaml"
T = 0.05
WARMUP = 500
PACE_S = 0.002      # idle before each command in the paced rows


def frames(db, n: int) -> tuple[list[can.Message], list[can.Message], can.Message]:
    """Pre-encoded frames (the planner's and the ECU's work, not ours): a slow sine steer at 30 km/h."""
    cmd_msg, rep_msg = db.get_message_by_name("SteeringCmd"), db.get_message_by_name("SteeringReport")
    commands, reports = [], []
    for k in range(n):
        u2_deg = 30.0 * math.sin(2 * math.pi * 0.2 * k * T)
        commands.append(can.Message(arbitration_id=cmd_msg.frame_id, is_extended_id=False, data=cmd_msg.encode(
            {"SCMD": round(u2_deg, 1), "EN": 1, "CLEAR": 0, "IGNORE": 0, "QUIET": 0, "CMD_TYPE": 0, "SVEL": 0,
             "COUNT": k % 256})))
        reports.append(can.Message(arbitration_id=rep_msg.frame_id, is_extended_id=False, data=rep_msg.encode(
            {"ANGLE": round(u2_deg * 0.95, 1), "CMD": round(u2_deg, 1), "TMODE": 0, "SPEED": 30.0,
             "TORQUE": 0.5, "ENABLED": 1, "OVERRIDE": 0, "FLTPWR": 0, "FLTWDC": 0, "FLTBUS1": 0,
             "FLTBUS2": 0, "FLTCAL": 0, "TMOUT": 0})))
    gyro_msg = db.get_message_by_name("GyroReport")
    gyro = can.Message(arbitration_id=gyro_msg.frame_id, is_extended_id=False,
                       data=gyro_msg.encode({"GYRO_ROLL": 0.0, "GYRO_YAW": 0.02}))
    return commands, reports, gyro


def one_node_model(path: Path, width: int) -> Path:
    """The floor: a single MatMul [1, width] × [width, 1] with the gateway's metadata."""
    weight = numpy_helper.from_array(np.full((width, 1), 0.01, dtype=np.float32), "w")
    graph = helper.make_graph([helper.make_node("MatMul", ["x", "w"], ["e_hat"])], "floor",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, [None, width])],
                              [helper.make_tensor_value_info("e_hat", TensorProto.FLOAT, [None, 1])], [weight])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


def time_predict(predictor: OnnxPredictor, x: np.ndarray, n: int) -> np.ndarray:
    clock = time.perf_counter_ns
    for _ in range(WARMUP):
        predictor.predict(x)
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        t0 = clock()
        predictor.predict(x)
        out[i] = clock() - t0
    return us(out)


def node_count(path: Path) -> int:
    return len(onnx.load(str(path)).graph.node)


def compute_cycles(cfg, commands, reports, gyro, cycles: int) -> tuple[np.ndarray, float]:
    """The budgeted compute: decode the report, feed the core, decode the command, run the core,
    encode the output, exactly as the loop calls them (no frame rules, no bus). Wall-clock per cycle,
    and the mean CPU time of this thread per cycle over a second pass."""
    w = build_wiring(cfg)
    codec, core = w.codec, w.core
    report_id, gyro_id = reports[0].arbitration_id, gyro.arbitration_id
    clock = time.perf_counter_ns
    out = np.empty(cycles, dtype=np.int64)

    def cycle(k: int, now: float) -> None:
        core.on_report(codec.decode_report(report_id, reports[k].data), now)
        command = codec.decode_command(commands[k].data)
        result = core.on_command(command.u2, command.enabled, now, None)
        codec.encode_command(result.u, command)

    for k in range(WARMUP + cycles):
        now = k * T
        core.on_report(codec.decode_report(gyro_id, gyro.data), now)   # keep the gyro fresh (not timed)
        t0 = clock()
        cycle(k, now)
        t1 = clock()
        if k >= WARMUP:
            out[k - WARMUP] = t1 - t0
    thread_clock = time.thread_time_ns
    c0 = thread_clock()
    for k in range(cycles):
        now = (WARMUP + cycles + k) * T
        core.on_report(codec.decode_report(gyro_id, gyro.data), now)
        cycle(k, now)
    return us(out), (thread_clock() - c0) / cycles / 1000.0


def loop_cycles(cfg, commands, reports, gyro, cycles: int) -> tuple[np.ndarray, dict]:
    """The same cycle through the loop's frame rules (`GatewayLoop.handle`): also the report's
    forwarding, the core lock, the output Message and the send (virtual buses nobody listens to,
    so no copy is made)."""
    tag = uuid.uuid4().hex[:8]
    planner, vehicle = (can.Bus(interface="virtual", channel=f"{side}-{tag}") for side in ("p", "v"))
    t = [0.0]
    loop = build_gateway(cfg, planner, vehicle, clock=lambda: t[0])
    clock = time.perf_counter_ns
    out = np.empty(cycles, dtype=np.int64)
    handle = loop.handle
    try:
        for k in range(WARMUP + cycles):
            t[0] = k * T
            handle(gyro, False)                      # keep the gyro fresh (not timed)
            t0 = clock()
            handle(reports[k], False)
            handle(commands[k], True)
            t1 = clock()
            if k >= WARMUP:
                out[k - WARMUP] = t1 - t0
        counters = loop.counters
    finally:
        loop.close()
        planner.shutdown()
        vehicle.shutdown()
    return us(out), counters


class _StampedBus(can.BusABC):
    """The vehicle bus for the paced rows: a virtual bus that notes when each frame is sent."""

    def __init__(self, channel: str):
        self._bus = can.Bus(interface="virtual", channel=channel)
        self.sent_ns = 0
        super().__init__(channel=channel)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent_ns = time.perf_counter_ns()
        self._bus.send(msg, timeout)

    def _recv_internal(self, timeout: float | None):
        return self._bus.recv(timeout), False

    def shutdown(self) -> None:
        self._bus.shutdown()
        super().shutdown()


def paced_cycles(cfg, commands, reports, gyro, cycles: int, pace_s: float, rounds: int = 4) -> dict:
    """Handle entry → the command's frame sent, with `pace_s` of sleep before each command (the
    daemon idles between commands 20-50 ms apart; cores idle, caches cool). Blocks alternate
    without and with a PM QoS request of 0 µs (realtime.hold_cpu_latency) where this process may
    make one. Returns the samples per variant."""
    from dbw_gateway import realtime

    tag = uuid.uuid4().hex[:8]
    planner, vehicle = can.Bus(interface="virtual", channel=f"p-{tag}"), _StampedBus(f"v-{tag}")
    t = [0.0]
    loop = build_gateway(cfg, planner, vehicle, clock=lambda: t[0])
    variants = ["idle states as the system sets them"]
    try:
        realtime.hold_cpu_latency(0)
        realtime.release_cpu_latency()
        variants.append("PM QoS cpu_latency_us=0")
    except OSError as exc:
        print(f"  (no PM QoS request possible here: {exc})")
    samples: dict[str, list[int]] = {v: [] for v in variants}
    clock = time.perf_counter_ns
    k = 0
    try:
        for _ in range(rounds):
            for variant in variants:
                if variant.startswith("PM QoS"):
                    realtime.hold_cpu_latency(0)
                for i in range(WARMUP // rounds + cycles // rounds):
                    t[0] = k * T
                    loop.handle(gyro, False)
                    loop.handle(reports[k % len(reports)], False)
                    time.sleep(pace_s)
                    t0 = clock()
                    loop.handle(commands[k % len(commands)], True)
                    if i >= WARMUP // rounds:
                        samples[variant].append(vehicle.sent_ns - t0)
                    k += 1
                realtime.release_cpu_latency()
    finally:
        realtime.release_cpu_latency()
        loop.close()
        planner.shutdown()
        vehicle.shutdown()
    return {v: us(np.array(x, dtype=np.int64)) for v, x in samples.items()}


def allocation(cfg, commands, reports, gyro, cycles: int) -> tuple[float, dict[int, int]]:
    """Net memory blocks per cycle and the collector's collections over `cycles` cycles through
    `loop.handle` after a warm-up: what the cycle leaves behind for the garbage collector."""
    tag = uuid.uuid4().hex[:8]
    planner, vehicle = (can.Bus(interface="virtual", channel=f"{side}-{tag}") for side in ("p", "v"))
    t = [0.0]
    loop = build_gateway(cfg, planner, vehicle, clock=lambda: t[0])
    collections: list[int] = []

    def on_gc(phase: str, info: dict) -> None:
        if phase == "stop":
            collections.append(info["generation"])

    def run(first: int, last: int) -> None:
        for k in range(first, last):
            t[0] = k * T
            loop.handle(gyro, False)
            loop.handle(reports[k % len(reports)], False)
            loop.handle(commands[k % len(commands)], True)

    try:
        run(0, WARMUP)
        gc.collect()
        gc.callbacks.append(on_gc)
        blocks = sys.getallocatedblocks()
        run(WARMUP, WARMUP + cycles)
        growth = (sys.getallocatedblocks() - blocks) / cycles
    finally:
        if on_gc in gc.callbacks:
            gc.callbacks.remove(on_gc)
        loop.close()
        planner.shutdown()
        vehicle.shutdown()
    return growth, {g: collections.count(g) for g in (0, 1, 2)}


def bench(config_path: Path, cycles: int, paced: bool = False) -> dict:
    cfg = load_config(config_path)
    commands, reports, gyro = frames(cfg.database, WARMUP + cycles)
    slept = paced_cycles(cfg, commands, reports, gyro, max(400, cycles // 10), PACE_S) if paced else {}
    whole, cpu_us = compute_cycles(cfg, commands, reports, gyro, cycles)
    handled, counters = loop_cycles(cfg, commands, reports, gyro, cycles)
    growth, collections = allocation(cfg, commands, reports, gyro, cycles)
    meta = cfg.model.metadata
    predictor = OnnxPredictor(cfg.model.path, meta)
    rng = np.random.default_rng(0)
    lo, hi = np.tile(meta.input_min, meta.taps), np.tile(meta.input_max, meta.taps)
    x = (lo + (hi - lo) * rng.random(meta.input_width)).astype(np.float32)
    return {"whole": whole, "handle": handled, "cpu_us": cpu_us, "counters": counters,
            "growth": growth, "collections": collections, "paced": slept,
            "predict": time_predict(predictor, x, cycles), "meta": meta, "nodes": node_count(cfg.model.path),
            "path": cfg.model.path}


def synthetic_config(tmp: Path) -> Path:
    meta = make_metadata(features=("command_in", "measured_angle", "speed"), taps=8,
                         input_min=(-50.0,) * 3, input_max=(50.0,) * 3)
    model, _ = write_mlp_model(tmp / "synthetic_8x3.onnx", meta, scale=0.05)
    data = yaml.safe_load(SHIPPED_CONFIG.read_text())
    data["dbc"] = str((SHIPPED_CONFIG.parent / data["dbc"]).resolve())
    data["model"] = {"path": str(model), "sha256": None}
    path = tmp / "synthetic.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def main() -> int:
    args = arguments(__doc__)
    cycles = 2000 if args.quick else 20000
    import dbw_gateway.core

    # the car runs the compiled build (`make wheel`, setup.py); `make bench` times both
    build, tag = gateway_build()
    results = Results("bench_cycle" + tag.replace(".", "_"))
    print(f"{load_line()}; build: {build} ({dbw_gateway.core.__file__})")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        rows = [("shipped", SHIPPED_CONFIG), ("synthetic", synthetic_config(tmp))]
        floors: dict[int, np.ndarray] = {}
        for name, config_path in rows:
            r = bench(config_path, cycles, paced=name == "shipped")
            width = r["meta"].input_width
            if width not in floors:
                floor_path = one_node_model(tmp / f"floor_{width}.onnx", width)
                floors[width] = time_predict(OnnxPredictor(floor_path, r["meta"]), np.zeros(width, np.float32),
                                             cycles)
            floor = floors[width]
            label = (f"{r['path'].name}: {r['nodes']}-node graph, {width} inputs "
                     f"({r['meta'].taps} taps x {len(r['meta'].features)} features)")
            core = r["counters"]["core"]
            print(f"{name}: {label}, {cycles} cycles")
            print(f"  compute cycle (report + command)     : {summary(r['whole'])}")
            print(f"  same through loop.handle (+ send)    : {summary(r['handle'])}")
            print(f"  of which predict (bound ONNX call)   : {summary(r['predict'])}")
            print(f"  floor: 1-node MatMul graph, same call: {summary(floor)}")
            print(f"  compute cycle, CPU time, mean          : {r['cpu_us']:.1f} µs")
            print(f"  per cycle through loop.handle: {r['growth']:+.2f} memory blocks net; garbage collections "
                  f"in {cycles} cycles: gen0 {r['collections'][0]}, gen1 {r['collections'][1]}, "
                  f"gen2 {r['collections'][2]}")
            print(f"  core counters: {core}")
            shipped = name == "shipped"
            if shipped:
                for i, (variant, x) in enumerate(r["paced"].items()):
                    print(f"  command to its frame sent, {PACE_S * 1e3:g} ms idle before each, {variant}: {summary(x)}")
                    results.add(f"cycle.{name}{tag}.paced{'.pm_qos' if i else ''}.p50",
                                f"command to frame sent after {PACE_S * 1e3:g} ms idle, {variant}, {build}, p50",
                                pct(x, 50), "µs", table=False)
            floor_key = f"floor.onnx_1node_{width}"
            results.add(f"cycle.{name}{tag}.p50", f"cycle, {name} model ({r['nodes']} nodes), {build}, p50",
                        pct(r["whole"], 50), "µs", budget=15.0 if shipped else 25.0, floor=floor_key)
            results.add(f"cycle.{name}{tag}.p99", f"cycle, {name} model, {build}, p99", pct(r["whole"], 99), "µs",
                        budget=50.0 if shipped else 100.0, floor=floor_key + ".p99")
            results.add(f"predict.{name}{tag}.p50", f"predict, {name} model, {build}, p50", pct(r["predict"], 50), "µs",
                        budget=5.0 if shipped else None, floor=floor_key)
            results.add(f"predict.{name}{tag}.p99", f"predict, {name} model, p99", pct(r["predict"], 99), "µs",
                        floor=floor_key + ".p99", table=False)
            results.add(f"cycle.{name}{tag}.handle.p50", f"cycle through loop.handle + send, {name} model, {build}, p50",
                        pct(r["handle"], 50), "µs", floor=floor_key, table=False)
            results.add(f"cycle.{name}{tag}.blocks", f"cycle, {name} model, memory blocks left per cycle (net)",
                        r["growth"], "blocks", table=False,
                        note=f"collections in {cycles} cycles: {r['collections']}")
            results.add(f"cycle.{name}{tag}.cpu", f"cycle, {name} model, CPU time mean", r["cpu_us"], "µs", table=False)
            if not any(f.key == floor_key for f in results.figures):
                results.add(floor_key, f"floor: onnxruntime call, 1-node graph, {width} inputs, p50",
                            pct(floor, 50), "µs", table=False)
                results.add(floor_key + ".p99", f"floor: onnxruntime call, 1-node graph, {width} inputs, p99",
                            pct(floor, 99), "µs", table=False)
    print(load_line())
    results.write(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
