"""One closed-loop evaluation run: simulator in lockstep with the real gateway loop on the bus.

A `Case` says what is driven (scenario, speed, actuator delay, dynamics model, seed, planner
look-ahead); a `Variant` says what the gateway does (pass-through = "original", or compensation with a
given predictor). Both variants of a case share the seed, the planner and the plant; only the gateway's
configuration differs, and the gateway is the real `GatewayLoop` built from the config with its
cycle records collected through its telemetry interface.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from ..config import GatewayConfig, load_config, validate_model_file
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
    # The family world (gateway/sim/world.py, issue 10); the defaults are today's simulator.
    vehicle: str = "mkz"
    actuator: str = "delay"
    planner: str = "pure_pursuit"
    setting: float | None = None         # the planner's setting; None = lookahead_gain_s (pure pursuit)
    command_hz: float = 20.0
    publish_lateral_error: bool = False  # the planner sends PlannerStatus (its own lateral error)
    duration_s: float | None = None      # a generated road's length in time (rich); None = its default
    # End the run where the car leaves the road, |lateral error| above this (m); None drives on.
    stop_off_road_m: float | None = None
    # End the run after this much simulated time at the latest (s); None: the scenario's own limit.
    max_duration_s: float | None = None

    @property
    def family(self) -> bool:
        """True when the case needs the family world (anything but today's car, ECU, planner, rate)."""
        return (self.vehicle, self.actuator, self.planner, self.command_hz, self.publish_lateral_error,
                self.setting) != ("mkz", "delay", "pure_pursuit", 20.0, False, None)

    @property
    def planner_setting(self) -> float:
        return self.lookahead_gain_s if self.setting is None else self.setting

    def label(self) -> str:
        speed = "" if self.speed_kmh is None else f" {self.speed_kmh:g} km/h"
        road = "" if self.road_seed is None else f" road={self.road_seed}"
        if not self.family:
            return (f"{self.scenario}{road}{speed} tau={self.delay_s:g}s {self.dynamics} "
                    f"k={self.lookahead_gain_s:g} seed={self.seed}")
        lat = " +lat" if self.publish_lateral_error else ""
        return (f"{self.vehicle}/{self.actuator}/{self.planner}={self.planner_setting:g}{lat} "
                f"{self.command_hz:g} Hz {self.scenario}{road}{speed} tau={self.delay_s:g}s {self.dynamics} "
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
    # the gateway config this variant starts from (None = the campaign's); e.g. a calibrated car's
    config_path: Path | None = None
    # the full correction from the first cycle (gain adaptation off, g = 1): what kp, ki, kd are tuned for
    full_gain: bool = False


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
    result: Any                           # dbw_gateway.sim.runner.SimResult (or campaign._Thin)
    records: list[dict]
    metrics: RunMetrics
    warmup: dict | None = None            # the warm-up drive before this run (warmup.WarmupSummary.as_dict)
    adaptation: dict | None = None        # final gain g of the gain adaptation and why (warmup.adaptation_state)


def variant_config(base: GatewayConfig, variant: Variant) -> GatewayConfig:
    """The gateway config for a variant: same buses, roles, limits; model and gains as the variant says."""
    comp = base.compensator
    names = {f.name for f in fields(comp)}
    if variant.model_path is None:
        off: dict[str, Any] = {"mode": "off"} if "mode" in names else {"enabled": False}
        return replace(base, model=None, compensator=replace(comp, **off))
    model = validate_model_file(Path(variant.model_path), None)
    extra: dict[str, Any] = dict(variant.compensator_overrides)
    if "mode" in names:
        extra.setdefault("mode", "on")   # a calibrated config starts in shadow; the evaluation compensates
    if "enabled" in names:
        extra.setdefault("enabled", True)
    comp = replace(comp,
                   kp=comp.kp if variant.kp is None else variant.kp,
                   ki=comp.ki if variant.ki is None else variant.ki,
                   kd=comp.kd if variant.kd is None else variant.kd,
                   **extra)
    adaptation = replace(base.adaptation, enabled=False) if variant.full_gain else base.adaptation
    return replace(base, model=model, compensator=comp, adaptation=adaptation)


_configs: dict[str, GatewayConfig] = {}


def config_for(variant: Variant, config_path: Path, base: GatewayConfig | None) -> GatewayConfig:
    """The variant's gateway config (its own file when it names one), loaded once per process."""
    path = Path(variant.config_path) if variant.config_path is not None else Path(config_path)
    if variant.config_path is None and base is not None:
        return variant_config(base, variant)
    key = str(path.resolve())
    if key not in _configs:
        _configs[key] = load_config(path, validate_model=False)
    return variant_config(_configs[key], variant)


def sim_inputs(case: Case, config_path: Path):
    """(scenario, SimSettings) for a case."""
    from ..sim.params import EcuParams, PlannerParams, SimParams
    from ..sim.runner import settings_from_config
    from ..sim.scenarios import get_scenario

    overrides: dict[str, float] = {} if case.speed_kmh is None else {"speed_kmh": case.speed_kmh}
    if case.road_seed is not None:
        overrides["seed"] = case.road_seed
    if case.duration_s is not None:
        overrides["duration_s"] = case.duration_s
    scenario = get_scenario(case.scenario, **overrides)
    if case.family:
        from ..sim.world import world_params

        params = world_params(vehicle=case.vehicle, actuator=case.actuator, planner=case.planner,
                              setting=case.planner_setting, command_hz=case.command_hz, delay_s=case.delay_s,
                              publish_lateral_error=case.publish_lateral_error)
        if scenario.name == "dlc":  # the ISO course's lane widths follow the car's width
            scenario = get_scenario(case.scenario, vehicle_width_m=params.vehicle.width_m, **overrides)
        settings = settings_from_config(config_path, seed=case.seed, model=case.dynamics, params=params)
        return scenario, _limits(case, scenario, settings)
    defaults = SimParams()
    params = replace(defaults,
                     ecu=replace(defaults.ecu if isinstance(defaults.ecu, EcuParams) else EcuParams(),
                                 tau_s=case.delay_s),
                     planner=replace(defaults.planner if isinstance(defaults.planner, PlannerParams)
                                     else PlannerParams(), lookahead_gain_s=case.lookahead_gain_s))
    settings = settings_from_config(config_path, seed=case.seed, model=case.dynamics, params=params)
    return scenario, _limits(case, scenario, settings)


def _limits(case: Case, scenario, settings):
    """The case's own end conditions on top of the scenario's: off the road, at most so long."""
    settings = replace(settings, stop_off_road_m=case.stop_off_road_m)
    if case.max_duration_s is not None:
        settings = replace(settings, max_duration_s=min(scenario.max_duration_s, case.max_duration_s))
    return settings


def run_variant(case: Case, variant: Variant, config_path: Path,
                base: GatewayConfig | None = None) -> RunOutcome:
    """Drive `case` with the real gateway loop configured as `variant` between planner and ECU."""
    from ..sim.runner import lockstep_gateway, run_lockstep

    config = config_for(variant, config_path, base)
    collector = RecordCollector()

    def factory(planner_bus, vehicle_bus, clock):
        return lockstep_gateway(config, planner_bus, vehicle_bus, clock, telemetry=collector)

    scenario, settings = sim_inputs(case, config_path)
    result = run_lockstep(scenario, settings, gateway_factory=factory)
    return RunOutcome(case=case, variant=variant.name, result=result, records=collector.records,
                      metrics=run_metrics(result, collector.records))
