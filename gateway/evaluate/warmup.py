"""The acceptance harness of issue 12: a warm-up drive, then the evaluation runs, in ONE gateway.

On a car the gateway is not started fresh for every manoeuvre: it has been driving, and its gain
adaptation (gateway/adaptation.py) has learned how much of its correction helps on this car. So an
evaluation run of a compensating gateway is preceded by a warm-up drive of at most
`MAX_WARMUP_S` on the same plant (a generated road that no evaluation scenario uses), and the
evaluation run uses the SAME `GatewayCore` afterwards: its delay line, estimates, gain g and guard
state carry over. Each lockstep run starts its simulated clock at 0, so the gateway sees the clock
shifted by an offset: time never goes back and the gap between two drives is `DRIVE_GAP_S`.

Several evaluation runs on one plant (the same warm-up: same plant and seed) share one warm-up drive:
it is driven once, then each evaluation run continues in a forked copy of the process
(`run_after_warmup`), which holds the warmed-up gateway exactly as it was, byte for byte, and sends
its outcome back through a pipe. So every run starts from the state the warm-up left, as if it had
been driven right before it, and the warm-up costs once per plant instead of once per scenario.
Copying the core with `copy.deepcopy` instead was tried and is wrong: it turns the feature buffer's
zero-copy numpy views into separate arrays, so the copy predicts from a frozen history (0.33 m
against 0.09 m of max error on the DLC). Where there is no fork (Windows) the warm-up is driven
again before each run, which gives the same result (tests/test_evaluate_family.py checks both ways
agree).
"""

from __future__ import annotations

import math
import os
import pickle
import traceback
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ..config import GatewayConfig
from .metrics import applied_share, run_metrics
from .runner import Case, RecordCollector, RunOutcome, Variant, config_for, sim_inputs

# Issue 12: the warm-up drive is at most 5 minutes of driving on that plant.
MAX_WARMUP_S = 300.0
# The warm-up road: the simulator's rich-excitation drive from a road seed that neither training
# (11-14), the held-out checks (21-25) nor the calibration recordings (31-36) use.
WARMUP_ROAD_SEED = 41
# Its length in time (the generator's target; the drive ends at the road's end, at most 2× this,
# which MAX_WARMUP_S caps).
WARMUP_DURATION_S = 260.0
# The warm-up's noise seed is the evaluation seed plus this, so it never equals an evaluation seed.
WARMUP_SEED_OFFSET = 1000
# Parked between two drives: longer than any staleness limit, so the gateway sees a fresh start of
# its inputs (as after a stop), but its learned state is kept.
DRIVE_GAP_S = 5.0


@dataclass(frozen=True)
class Warmup:
    """How the warm-up drive is driven (defaults: the protocol's)."""

    road_seed: int = WARMUP_ROAD_SEED
    duration_s: float = WARMUP_DURATION_S
    seed_offset: int = WARMUP_SEED_OFFSET

    def case_for(self, case: Case) -> Case:
        """The warm-up drive before `case`: same car, actuator, planner, setting, rate, delay; at most
        `MAX_WARMUP_S` of driving."""
        return replace(case, scenario="rich", speed_kmh=None, road_seed=self.road_seed,
                       duration_s=self.duration_s, seed=case.seed + self.seed_offset, max_duration_s=MAX_WARMUP_S)


def _find_adaptation(core: Any) -> Any | None:
    """The object holding g (contract C: the core's `supervisor`, with `gain` and `observe`), if any.

    None for the default supervisor that keeps g = 1 (`UnitGain`) and for a core without the seam.
    """
    obj = getattr(core, "supervisor", None)
    if obj is None:
        obj = next((o for o in vars(core).values() if hasattr(o, "gain") and callable(getattr(o, "observe", None))),
                   None)
    if obj is None or type(obj).__name__ == "UnitGain":
        return None
    return obj


def adaptation_state(core: Any) -> dict:
    """{"g": the gain g now, "reason": why, "present": whether the core adapts g at all}."""
    obj = _find_adaptation(core)
    if obj is None:
        return {"g": 1.0, "reason": "no gain adaptation in this gateway (g = 1)", "present": False}
    reason = getattr(obj, "reason", "")
    if not isinstance(reason, str):
        reason = str(reason)
    return {"g": float(obj.gain), "reason": reason, "present": True}


def g_series(records: list[dict]) -> list[float]:
    """g per cycle record, from the record field the adaptation adds (1.0 where there is none)."""
    out = []
    for r in records:
        value = r.get("g", r.get("adaptation_gain"))
        out.append(1.0 if value is None else float(value))
    return out


class _OffsetClock:
    """The gateway's clock: the lockstep run's simulated time plus an offset (time never goes back)."""

    def __init__(self, clock, offset: float) -> None:
        self._clock = clock
        self.offset = offset

    def __call__(self) -> float:
        return self._clock() + self.offset


def _drive(case: Case, config: GatewayConfig, config_path: Path, wiring, offset: float):
    """One lockstep run with the loop built on `wiring` (its core), the clock shifted by `offset`."""
    from ..loop import GatewayLoop
    from ..sim.runner import lockstep_config, run_lockstep

    collector = RecordCollector()
    config = lockstep_config(config)

    def factory(planner_bus, vehicle_bus, clock):
        return GatewayLoop(config, None, planner_bus, vehicle_bus, telemetry=collector,
                           clock=_OffsetClock(clock, offset), wiring=wiring)

    scenario, settings = sim_inputs(case, config_path)
    result = run_lockstep(scenario, settings, gateway_factory=factory)
    return result, collector.records


def _build_wiring(config: GatewayConfig):
    """The wiring a warm-up and the drives after it share, built as lockstep runs build theirs."""
    from ..sim.runner import lockstep_config
    from ..wiring import build_wiring

    return build_wiring(lockstep_config(config))


def warmup_summary(records: list[dict], duration_s: float, completed: bool, state: dict,
                   left_road: bool = False) -> dict:
    """What the report keeps of a warm-up drive: its length, whether it ended off the road, g over time
    (thinned), its largest and its final value."""
    g = g_series(records)
    t = [float(r["t"]) for r in records]
    step = max(1, len(g) // 400)
    return {"duration_s": duration_s, "completed": completed, "left_road": left_road,
            "g_max": max(g, default=0.0), "t": t[::step], "g": g[::step],
            "g_final": state["g"], "g_reason": state["reason"], "adaptation_present": state["present"],
            "applied_share": applied_share(records)}


def run_with_warmup(case: Case, variant: Variant, config_path: Path, *, base: GatewayConfig | None = None,
                    warmup: Warmup | None = None) -> RunOutcome:
    """`case` right after a warm-up drive on its plant, in the same gateway core (see the module doc)."""
    warmup = warmup or Warmup()
    config = config_for(variant, config_path, base)
    wiring = _build_wiring(config)
    w_result, w_records = _drive(warmup.case_for(case), config, config_path, wiring, 0.0)
    state = adaptation_state(wiring.core)
    summary = warmup_summary(w_records, float(w_result.duration_s), bool(w_result.completed), state,
                             w_result.left_road)
    offset = (float(w_result.t[-1]) if len(w_result.t) else 0.0) + DRIVE_GAP_S
    result, records = _drive(case, config, config_path, wiring, offset)
    return RunOutcome(case=case, variant=variant.name, result=result, records=records,
                      metrics=run_metrics(result, records), warmup=summary,
                      adaptation=adaptation_state(wiring.core))


def run_after_warmup(cases: list[Case], variant: Variant, config_path: Path, *, base: GatewayConfig | None = None,
                     warmup: Warmup | None = None, keep_series: bool = True) -> list[RunOutcome]:
    """Each of `cases` (one plant and seed: one warm-up) after ONE warm-up drive, each in a fork of it."""
    warmup = warmup or Warmup()
    if len(cases) <= 1 or not hasattr(os, "fork"):
        return [_thin(run_with_warmup(c, variant, config_path, base=base, warmup=warmup), keep_series) for c in cases]
    warm_case = warmup.case_for(cases[0])
    if any(warmup.case_for(c) != warm_case for c in cases):
        raise ValueError("run_after_warmup: the cases do not share one warm-up drive")
    config = config_for(variant, config_path, base)
    wiring = _build_wiring(config)
    w_result, w_records = _drive(warm_case, config, config_path, wiring, 0.0)
    summary = warmup_summary(w_records, float(w_result.duration_s), bool(w_result.completed),
                             adaptation_state(wiring.core), w_result.left_road)
    offset = (float(w_result.t[-1]) if len(w_result.t) else 0.0) + DRIVE_GAP_S
    outcomes: list[RunOutcome] = []
    for case in cases:
        read_fd, write_fd = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: the warmed-up gateway as it is; one run, the outcome to the parent
            code = 0
            try:
                os.close(read_fd)
                result, records = _drive(case, config, config_path, wiring, offset)
                out = RunOutcome(case=case, variant=variant.name, result=result, records=records,
                                 metrics=run_metrics(result, records), warmup=summary,
                                 adaptation=adaptation_state(wiring.core))
                payload = pickle.dumps(("ok", _thin(out, keep_series)))
            except BaseException:  # noqa: BLE001 - everything goes back to the parent
                payload = pickle.dumps(("error", traceback.format_exc()))
                code = 1
            with os.fdopen(write_fd, "wb") as pipe:
                pipe.write(payload)
            os._exit(code)
        os.close(write_fd)
        with os.fdopen(read_fd, "rb") as pipe:
            payload = pipe.read()
        os.waitpid(pid, 0)
        status, value = pickle.loads(payload) if payload else ("error", "the forked run died without a word")
        if status != "ok" or not isinstance(value, RunOutcome):
            raise RuntimeError(f"{case.label()}: run after the warm-up failed:\n{value}")
        outcomes.append(value)
    return outcomes


class Thin:
    """What a summary needs of a SimResult once its time series are no longer wanted (small to pickle)."""

    def __init__(self, result) -> None:
        self.completed = result.completed
        self.duration_s = result.duration_s
        self.left_road = result.left_road


def _thin(out: RunOutcome, keep_series: bool) -> RunOutcome:
    if not keep_series:
        out.records = []
        out.result = Thin(out.result)
    return out


def final_g(outcome: RunOutcome) -> float:
    """g at the end of an evaluation run (NaN for a gateway that does not compensate)."""
    return math.nan if outcome.adaptation is None else float(outcome.adaptation["g"])
