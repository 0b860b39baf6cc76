"""Real-time factor of the lockstep simulator on the ISO double lane change (24 s of driving at 30 km/h).

Target (README benchmarks): single-track model ≥ 50× real time on one core, with the real gateway loop in
pass-through between planner and ECU on virtual buses. Also printed: the command relay and the plain
forwarding bridge instead of the gateway, the multi-body model, logging to .blf, and the rich drive.
The wall time counts the run loop (not building the gateway). Pin to one core with `taskset -c 0`.
Targets (issue 13): single-track ≥ 100×, multi-body ≥ 40× real time. The lockstep gateway forwards
nothing (`lockstep_gateway`: nothing simulated reads a forwarded frame). Floors: the command relay (the
planner's frames relayed, the reports read and dropped: the same bus work, nothing of the gateway), the
plain forwarding bridge (both ways, as the gateway forwarded before) and the plant alone (planner, ECU, vehicle model and
sensors stepped in the same order, the planner's frame handed straight to the ECU: no bus, no gateway),
which bounds what any gateway could reach.
Run: python tests/bench/bench_sim.py [--json PATH] [--quick]   (from the repository root)
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from dbw_gateway.sim.plant import Plant, SimSettings  # noqa: E402
from dbw_gateway.sim.runner import bridge_factory, relay_factory, run_lockstep  # noqa: E402
from dbw_gateway.sim.scenarios import get_scenario  # noqa: E402
from tests.bench.common import Results, arguments, load_line  # noqa: E402

REPEATS = 3


def measure(label: str, scenario_name: str, repeats: int = REPEATS, **kwargs) -> float:
    scenario = get_scenario(scenario_name)
    factors = []
    result = None
    for seed in range(repeats):
        result = run_lockstep(scenario, SimSettings(seed=seed, model=kwargs.get("model", "st")),
                              gateway_factory=kwargs.get("gateway_factory"), log_path=kwargs.get("log_path"))
        factors.append(result.realtime_factor)
    per_step_us = result.wall_time_s / len(result.t) * 1e6
    print(f"{label:<48} sim {result.duration_s:6.1f} s  real-time factor median {statistics.median(factors):6.1f}x "
          f"(min {min(factors):5.1f}, max {max(factors):5.1f}, n={repeats})  {per_step_us:5.0f} us/step")
    return statistics.median(factors)


def plant_alone(label: str, scenario_name: str, model: str, repeats: int = REPEATS) -> float:
    """The floor: the same plant steps, frames built and encoded as in a run, the planner's command
    frame handed to the ECU directly and the reports dropped (no bus, no gateway)."""
    scenario = get_scenario(scenario_name)
    factors = []
    for seed in range(repeats):
        plant = Plant(scenario, SimSettings(seed=seed, model=model))
        started = time.perf_counter()
        while not plant.finished:
            for msg in plant.planner_frames():
                plant.on_vehicle_frame(msg)
            plant.advance()
            plant.report_frames()
        wall = time.perf_counter() - started
        factors.append(plant.now / wall)
    print(f"{label:<48} real-time factor median {statistics.median(factors):6.1f}x "
          f"(min {min(factors):5.1f}, max {max(factors):5.1f}, n={repeats})")
    return statistics.median(factors)


def main() -> int:
    args = arguments(__doc__)
    repeats = 1 if args.quick else REPEATS
    results = Results("bench_sim")
    affinity = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    print(f"python {sys.version.split()[0]}, cpus allowed {affinity}; {load_line()}")
    st = measure("dlc st, gateway loop pass-through, no forwarding", "dlc", repeats)
    relay = measure("dlc st, command relay (reports read, dropped)", "dlc", repeats,
                    gateway_factory=relay_factory)
    bridge = measure("dlc st, plain forwarding bridge, both ways", "dlc", repeats, gateway_factory=bridge_factory)
    st_plant = plant_alone("dlc st, plant alone (no bus, no gateway)", "dlc", "st", repeats)
    results.add("sim.st", "lockstep simulation, single-track, real gateway loop", st, "x real time",
                budget=100.0, at_least=True, floor="sim.st_relay")
    results.add("sim.st_relay", "lockstep simulation, single-track, command relay (no gateway)", relay, "x real time")
    results.add("sim.st_bridge", "lockstep simulation, single-track, plain forwarding bridge", bridge, "x real time",
                table=False)
    results.add("sim.st_plant", "single-track plant alone (no bus, no gateway)", st_plant, "x real time",
                table=False)
    if not args.quick:
        with tempfile.TemporaryDirectory() as tmp:
            measure("dlc st, gateway loop, .blf log", "dlc", log_path=Path(tmp) / "dlc.blf")
    mb = measure("dlc mb (multi-body, RK4 5 ms), gateway loop", "dlc", min(repeats, 3), model="mb")
    mb_plant = plant_alone("dlc mb, plant alone (no bus, no gateway)", "dlc", "mb", min(repeats, 3))
    results.add("sim.mb", "lockstep simulation, multi-body, real gateway loop", mb, "x real time",
                budget=40.0, at_least=True, floor="sim.mb_plant")
    results.add("sim.mb_plant", "multi-body plant alone (no bus, no gateway)", mb_plant, "x real time",
                table=False)
    if not args.quick:
        measure("rich st (training drive), gateway loop", "rich", repeats=2)
    print(load_line())
    results.write(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
