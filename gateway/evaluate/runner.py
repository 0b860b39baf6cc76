"""One closed-loop evaluation run: simulator in lockstep with the real gateway loop on the bus.

A `Case` says what is driven (scenario, speed, actuator delay, dynamics model, seed, planner
look-ahead); a `Variant` says what the gateway does (pass-through = "original", or compensation with a
given predictor). Both variants of a case share the seed, the planner and the plant; only the gateway's
configuration differs, and the gateway is the real `GatewayLoop` built from the config with its
cycle records collected through its telemetry interface.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from ..config import GatewayConfig, load_config, validate_model_file
from ..loop import build_gateway
from .metrics import RunMetrics, run_metrics

ORIGINAL = "original"


@dataclass(frozen=True)
class Case:
    """What is driven. `speed_kmh=None` keeps the scenario's own speed."""

    scenario: str = "dlc"
    speed_kmh: float | None = None
    delay_s: float = 0.2
    dynamics: str = "st"                 # "st" single-track, "mb" multi-body
    seed: int = 1
    lookahead_gain_s: float = 0.3        # pure pursuit ld = ld0 + k·v
    road_seed: int | None = None         # the road of a generated scenario (rich); None = its default

    def label(self) -> str:
        speed = "" if self.speed_kmh is None else f" {self.speed_kmh:g} km/h"
        road = "" if self.road_seed is None else f" road={self.road_seed}"
        return (f"{self.scenario}{road}{speed} tau={self.delay_s:g}s {self.dynamics} k={self.lookahead_gain_s:g} "
                f"seed={self.seed}")


@dataclass(frozen=True)
class Variant:
    """What the gateway does: `model_path=None` = pass-through (the paper's "original")."""

    name: str
    model_path: Path | None = None
    kp: float | None = None              # gains override the config's (None = keep)
    ki: float | None = None
    kd: float | None = None
    # other compensator fields to override, e.g. (("gain_schedule_accel_m_s2", (0.5, 1.5)),)
    compensator_overrides: tuple[tuple[str, object], ...] = ()


class RecordCollector:
    """The gateway's telemetry sink in lockstep: keeps every cycle record in memory."""

    def __init__(self) -> None:
        self.records: list[dict] = []

    def publish_cycle(self, record: dict) -> None:
        self.records.append(record)

    def close(self) -> None:
        pass


@dataclass
class RunOutcome:
    case: Case
    variant: str
    result: object                        # gateway.sim.runner.SimResult
    records: list[dict]
    metrics: RunMetrics


def variant_config(base: GatewayConfig, variant: Variant) -> GatewayConfig:
    """The gateway config for a variant: same buses, roles, limits; model and gains as the variant says."""
    comp = base.compensator
    if variant.model_path is None:
        return replace(base, model=None, compensator=replace(comp, enabled=False))
    model = validate_model_file(Path(variant.model_path), None)
    comp = replace(comp, enabled=True,
                   kp=comp.kp if variant.kp is None else variant.kp,
                   ki=comp.ki if variant.ki is None else variant.ki,
                   kd=comp.kd if variant.kd is None else variant.kd,
                   **dict(variant.compensator_overrides))
    return replace(base, model=model, compensator=comp)


def sim_inputs(case: Case, config_path: Path):
    """(scenario, SimSettings) for a case."""
    from ..sim.params import EcuParams, PlannerParams, SimParams
    from ..sim.runner import settings_from_config
    from ..sim.scenarios import get_scenario

    overrides: dict[str, float] = {} if case.speed_kmh is None else {"speed_kmh": case.speed_kmh}
    if case.road_seed is not None:
        overrides["seed"] = case.road_seed
    scenario = get_scenario(case.scenario, **overrides)
    defaults = SimParams()
    params = replace(defaults,
                     ecu=replace(defaults.ecu if isinstance(defaults.ecu, EcuParams) else EcuParams(),
                                 tau_s=case.delay_s),
                     planner=replace(defaults.planner if isinstance(defaults.planner, PlannerParams)
                                     else PlannerParams(), lookahead_gain_s=case.lookahead_gain_s))
    settings = settings_from_config(config_path, seed=case.seed, model=case.dynamics, params=params)
    return scenario, settings


def run_variant(case: Case, variant: Variant, config_path: Path,
                base: GatewayConfig | None = None) -> RunOutcome:
    """Drive `case` with the real gateway loop configured as `variant` between planner and ECU."""
    from ..sim.runner import run_lockstep

    base = base or load_config(config_path, validate_model=False)
    config = variant_config(base, variant)
    collector = RecordCollector()

    def factory(planner_bus, vehicle_bus, clock):
        return build_gateway(config, planner_bus=planner_bus, vehicle_bus=vehicle_bus, clock=clock,
                             telemetry=collector)

    scenario, settings = sim_inputs(case, config_path)
    result = run_lockstep(scenario, settings, gateway_factory=factory)
    return RunOutcome(case=case, variant=variant.name, result=result, records=collector.records,
                      metrics=run_metrics(result, collector.records))
