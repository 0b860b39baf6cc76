"""A/B of the lockstep simulator's speed between two source trees, in one process, runs interleaved.

Both trees' `gateway` packages are loaded side by side (tests/bench/ab_cycle.py explains how) and
run the same scenario, seed and model in turn (A B B A ...), each through its own real gateway loop
in pass-through, the way bench_sim.py measures. Each pair is also compared array by array (every
time series the run records, and the frame counts): a speed-up that changed a result fails here.

Usage (from the repository root):
    python tests/bench/ab_sim.py OTHER_TREE [--model st|mb] [--pairs N] [--scenario dlc]
prints each tree's real-time factors (wall clock, as bench_sim.py) and the same on this thread's
CPU time (sim time / CPU time: what the code costs, less disturbed by other processes taking the
CPU away than the wall clock), and the median of B/A over the pairs for both.
"""

from __future__ import annotations

import argparse
import importlib
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tests.bench.ab_cycle import REPO, load_tree  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("other", type=Path, help="the other source tree (A); this one is B")
    parser.add_argument("--model", choices=("st", "mb"), default="st")
    parser.add_argument("--pairs", type=int, default=6)
    parser.add_argument("--scenario", default="dlc")
    args = parser.parse_args()
    trees = (args.other.resolve(), REPO)
    sims = []
    for tree, name in zip(trees, ("gw_a", "gw_b"), strict=True):
        load_tree(tree, name)
        sims.append(tuple(importlib.import_module(f"{name}.sim.{m}") for m in ("runner", "plant", "scenarios")))

    def run(j: int, seed: int):
        runner, plant, scenarios = sims[j]
        scenario, settings = scenarios.get_scenario(args.scenario), plant.SimSettings(seed=seed, model=args.model)
        cpu0 = time.thread_time()
        result = runner.run_lockstep(scenario, settings)
        return result, result.duration_s / (time.thread_time() - cpu0)

    load_before = os.getloadavg()
    run(0, 0), run(1, 0)                                   # warm-up (imports, caches)
    factors: list[list[float]] = [[], []]
    cpu_factors: list[list[float]] = [[], []]
    for pair in range(args.pairs):
        results = {}
        for j in ((0, 1) if pair % 2 == 0 else (1, 0)):
            results[j], cpu_factor = run(j, pair)
            factors[j].append(results[j].realtime_factor)
            cpu_factors[j].append(cpu_factor)
        a, b = results[0], results[1]
        # planner_received counts what the gateway forwarded to the planner side, which lockstep
        # runs stopped doing (lockstep_gateway); every other count must agree
        same = _counts(a.frames) == _counts(b.frames) and all(
            np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True)
            for f, v in vars(a).items() if isinstance(v, np.ndarray))
        if not same:
            print(f"pair {pair} (seed {pair}): the trees' runs differ")
            return 1
    ratios = [b / a for a, b in zip(factors[0], factors[1], strict=True)]
    cpu_ratios = [b / a for a, b in zip(cpu_factors[0], cpu_factors[1], strict=True)]
    print(f"lockstep {args.scenario}, model {args.model}, real gateway loop in pass-through, {args.pairs} pairs "
          f"(seeds 0-{args.pairs - 1}), interleaved; every pair's arrays identical")
    print(f"A = {args.other}, B = {REPO}; load average {load_before[0]:.2f} before, {os.getloadavg()[0]:.2f} after")
    print(f"  A real-time factor median {statistics.median(factors[0]):6.1f}x (min {min(factors[0]):.1f}, "
          f"max {max(factors[0]):.1f})")
    print(f"  B real-time factor median {statistics.median(factors[1]):6.1f}x (min {min(factors[1]):.1f}, "
          f"max {max(factors[1]):.1f})")
    print(f"  B/A per pair {' '.join(f'{r:.2f}' for r in ratios)}; median {statistics.median(ratios):.3f}")
    for name, values in (("A", cpu_factors[0]), ("B", cpu_factors[1])):
        print(f"  {name} on CPU time: sim time / CPU time median {statistics.median(values):6.1f}x "
              f"(min {min(values):.1f}, max {max(values):.1f})")
    print(f"  B/A on CPU time per pair {' '.join(f'{r:.2f}' for r in cpu_ratios)}; "
          f"median {statistics.median(cpu_ratios):.3f}")
    return 0


def _counts(frames: dict[str, int]) -> dict[str, int]:
    return {name: n for name, n in frames.items() if name != "planner_received"}


if __name__ == "__main__":
    sys.exit(main())
