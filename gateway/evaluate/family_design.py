"""Which cases `evaluate family` drives: the full product of the family's axes, or a covering design.

The axes are the family world's (gateway/sim/world.py): vehicles × steering actuators × planners, each
planner at two settings (protocol.FAMILY_SETTINGS: the tuning rule's tightest admissible one and the
planner's own best one by max error, both chosen on tuning seeds), command rates × actuator delays ×
scenarios (the DLC, the U-turn and two held-out rich roads), evaluation seeds only, each planner once
publishing its own lateral error on CAN and once not.

The full product is hours of CPU. The default covering design keeps what a reviewer needs to see:
every vehicle × actuator × planner combination at each command rate and at each delay at least once
(three plants per combination, rate and delay paired in a Latin square that rotates with the
combination, so all nine rate × delay pairs occur; the two settings alternate), every scenario on
every combination (each plant drives the DLC and one of two sets, road 21 or U-turn + road 22,
alternating, so each combination drives all four; the DLC on every plant, because it is the paper's
manoeuvre and the one that shows what the correction does at a planner's own best setting: with the
DLC on half the plants, the own-best plants at τ = 0.2 s drove only the U-turn and road 22, where
the correction moves max error by ±0.4 %), and every paper-like DLC case: each combination at 20 Hz,
τ = 0.2 s, the rule's setting, 30 km/h.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

from . import protocol
from .runner import Case
from .verdict import DIVERGED_MAX_ERROR_M

COMMAND_RATES_HZ = (20.0, 50.0, 100.0)
DELAYS_S = (0.1, 0.2, 0.3)
SETTING_KINDS = ("rule", "best")
# The evaluation scenarios: the paper's DLC at 30 km/h, the U-turn, two held-out rich roads.
DLC_SPEED_KMH = 30.0
HELDOUT_ROADS = protocol.HELDOUT_ROAD_SEEDS[:2]
# The held-out roads are driven for this long (the generator's target; about 80 s of driving): the
# full 180 s roads of `evaluate drives` would be two thirds of the campaign's CPU.
ROAD_DURATION_S = 60.0
SCENARIOS = ("dlc", "uturn", *(f"road{r}" for r in HELDOUT_ROADS))
# The covering design's two scenario sets (each plant drives one; each combination both).
SCENARIO_SETS = (("dlc", SCENARIOS[2]), ("dlc", "uturn", SCENARIOS[3]))
# The paper's case, per combination.
PAPER_RATE_HZ = 20.0
PAPER_DELAY_S = 0.2


@dataclass(frozen=True)
class Plant:
    """One closed loop the gateway is put into: car, actuator, planner at a setting, rate, delay."""

    vehicle: str
    actuator: str
    planner: str
    setting_kind: str        # "rule" | "best"
    command_hz: float
    delay_s: float

    @property
    def setting(self) -> float:
        return protocol.family_setting(self.planner, self.setting_kind)

    @property
    def calibration_key(self) -> tuple[str, str, float]:
        """What a calibration is fitted to: the car, its actuator, its delay (not the planner)."""
        return (self.vehicle, self.actuator, self.delay_s)


def axes() -> dict[str, Any]:
    """The world's axes (contract A); only today's car, ECU and planner while world.py is missing."""
    try:
        from ..sim import world
    except ImportError:
        return {"vehicles": ("mkz",), "actuators": ("delay",), "planners": ("pure_pursuit",),
                "rates": COMMAND_RATES_HZ, "world": False}
    return {"vehicles": tuple(world.VEHICLES), "actuators": tuple(world.ACTUATORS),
            "planners": tuple(world.PLANNERS),
            "rates": tuple(float(r) for r in getattr(world, "COMMAND_RATES_HZ", COMMAND_RATES_HZ)), "world": True}


def combinations(ax: dict[str, Any]) -> list[tuple[str, str, str]]:
    return list(itertools.product(ax["vehicles"], ax["actuators"], ax["planners"]))


def full_design(ax: dict) -> list[tuple[Plant, tuple[str, ...]]]:
    """Every plant of the product, every scenario."""
    return [(Plant(v, a, p, kind, r, d), SCENARIOS)
            for (v, a, p) in combinations(ax) for kind in SETTING_KINDS for r in ax["rates"] for d in DELAYS_S]


def covering_design(ax: dict) -> list[tuple[Plant, tuple[str, ...]]]:
    """Three plants per combination (each rate once, each delay once, Latin square) + the paper-like DLC."""
    rates, delays = ax["rates"], DELAYS_S
    out: list[tuple[Plant, tuple[str, ...]]] = []
    for i, (v, a, p) in enumerate(combinations(ax)):
        plants = []
        for j, rate in enumerate(rates):
            delay = delays[(i + j) % len(delays)]
            kind = SETTING_KINDS[(i + j) % len(SETTING_KINDS)]
            plants.append(Plant(v, a, p, kind, rate, delay))
        out += [(plant, SCENARIO_SETS[(i + j) % len(SCENARIO_SETS)]) for j, plant in enumerate(plants)]
        paper = Plant(v, a, p, "rule", PAPER_RATE_HZ, PAPER_DELAY_S)
        if paper not in plants:
            out.append((paper, ("dlc",)))
    return out


def select(design: list[tuple[Plant, tuple[str, ...]]], *, rates=None, delays=None,
           setting_kinds=None) -> list[tuple[Plant, tuple[str, ...]]]:
    """The design's plants at the given command rates, delays and setting kinds (None = any): one plant
    picked out of the design (e.g. `--full` then one rate, delay and setting) without changing which
    plants the covering design drives (filtering the axes would rotate its Latin square)."""
    return [(p, sc) for p, sc in design
            if (not rates or p.command_hz in rates) and (not delays or p.delay_s in delays)
            and (not setting_kinds or p.setting_kind in setting_kinds)]


def scenario_case(plant: Plant, scenario: str, seed: int, publish_lateral_error: bool) -> Case:
    """The simulator case of one plant and scenario name (see SCENARIOS).

    Every family run (and the warm-up before it) ends where the car leaves the road: that run is
    `diverged` whatever follows, a safety driver would take over there, and driving on off the road
    was half the CPU on the plants that diverge (docs/evaluation.md)."""
    # pure pursuit's setting is its look-ahead gain (Case.lookahead_gain_s); others carry `setting`
    setting = None if plant.planner == "pure_pursuit" else plant.setting
    common: dict[str, Any] = dict(vehicle=plant.vehicle, actuator=plant.actuator, planner=plant.planner, setting=setting,
                  command_hz=plant.command_hz, delay_s=plant.delay_s, seed=seed,
                  publish_lateral_error=publish_lateral_error, lookahead_gain_s=plant.setting,
                  stop_off_road_m=DIVERGED_MAX_ERROR_M)
    if scenario == "dlc":
        return Case(scenario="dlc", speed_kmh=DLC_SPEED_KMH, **common)
    if scenario == "uturn":
        return Case(scenario="uturn", **common)
    if scenario.startswith("road"):
        return Case(scenario="rich", road_seed=int(scenario[4:]), duration_s=ROAD_DURATION_S, **common)
    raise ValueError(f"unknown family scenario {scenario!r}")


def scenario_name(case: Case) -> str:
    return f"road{case.road_seed}" if case.scenario == "rich" else case.scenario


def is_paper_like(plant: Plant, scenario: str) -> bool:
    return (scenario == "dlc" and plant.setting_kind == "rule" and plant.command_hz == PAPER_RATE_HZ
            and plant.delay_s == PAPER_DELAY_S)


def check_coverage(design: list[tuple[Plant, tuple[str, ...]]], ax: dict) -> list[str]:
    """What a covering design misses (empty = every combination at each rate and each delay, the
    paper-like DLC, and the DLC at each setting)."""
    missing = []
    for (v, a, p) in combinations(ax):
        mine = [pl for pl, sc in design if (pl.vehicle, pl.actuator, pl.planner) == (v, a, p) and len(sc) > 1]
        seen = {s for pl, sc in design if (pl.vehicle, pl.actuator, pl.planner) == (v, a, p) for s in sc}
        missing += [f"{v}/{a}/{p} never drives {s}" for s in SCENARIOS if s not in seen]
        for rate in ax["rates"]:
            if not any(pl.command_hz == rate for pl in mine):
                missing.append(f"{v}/{a}/{p} at {rate:g} Hz")
        for delay in DELAYS_S:
            if not any(pl.delay_s == delay for pl in mine):
                missing.append(f"{v}/{a}/{p} at tau {delay:g} s")
        if not any(is_paper_like(pl, s) for pl, sc in design for s in sc
                   if (pl.vehicle, pl.actuator, pl.planner) == (v, a, p)):
            missing.append(f"{v}/{a}/{p} paper-like DLC")
        for kind in SETTING_KINDS:
            if not any(pl.setting_kind == kind and "dlc" in sc for pl, sc in design
                       if (pl.vehicle, pl.actuator, pl.planner) == (v, a, p)):
                missing.append(f"{v}/{a}/{p} DLC at the {kind} setting")
    return missing
