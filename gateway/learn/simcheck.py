"""`calibrate`'s closed-loop estimate: the ISO double lane change in the simulator, with the steering
actuator fitted to the logs, driven in pass-through, with the input config's model and with the
calibrated one (same seeds, planner and plant; the real gateway loop in lockstep).

An estimate, not the evaluation: the simulated car is the simulator's (its vehicle dynamics, the
fitted delay and lag, the simulator's defaults for the rest of the actuator), and only a few
evaluation seeds are driven, with the gain adaptation off (g = 1: the full correction, where the
gateway's adaptation would start at g = 0 and raise it only as the loop shows it helps).
`dbw-gateway evaluate` is the judge.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from .actuator_fit import ActuatorFit

SCENARIO = "dlc"
LOOKAHEAD_GAIN_S = 0.30         # the rule's look-ahead at 30 km/h (dbw_gateway.evaluate.protocol)
SEEDS = (1, 2)                  # evaluation seeds (never the tuning seeds)


@dataclass(frozen=True)
class ClosedLoopRow:
    variant: str
    seed: int
    max_abs_lateral_error_m: float
    rms_lateral_error_m: float
    rms_sw_rate_rad_s: float
    completed: bool

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def _full_gain(config):
    """The config with the gain adaptation off (g = 1 from the first cycle): without the evaluation's
    warm-up drive the adaptation would still hold g at its initial 0 through one short DLC, and every
    gateway would drive as pass-through. The estimate therefore shows the full correction."""
    settings = getattr(config, "adaptation", None)
    if settings is None or not getattr(settings, "enabled", False):
        return config
    return replace(config, adaptation=replace(settings, enabled=False))


def closed_loop_estimate(config_path: Path, models: dict[str, Path | None], fit: ActuatorFit,
                         seeds: tuple[int, ...] = SEEDS, progress=None) -> list[ClosedLoopRow]:
    """One DLC run per variant (name → model file, None = pass-through) and seed on the fitted plant."""
    from ..config import load_config
    from ..evaluate.metrics import run_metrics
    from ..evaluate.runner import RecordCollector, Variant, variant_config
    from ..loop import build_gateway
    from ..sim.params import EcuParams, PlannerParams, SimParams
    from ..sim.runner import run_lockstep, settings_from_config
    from ..sim.scenarios import get_scenario

    base = load_config(config_path, validate_model=False)
    defaults = SimParams()
    ecu = defaults.ecu if isinstance(defaults.ecu, EcuParams) else EcuParams()
    planner = defaults.planner if isinstance(defaults.planner, PlannerParams) else PlannerParams()
    params = replace(defaults, ecu=replace(ecu, tau_s=fit.delay_s, lag_s=fit.lag_s),
                     planner=replace(planner, lookahead_gain_s=LOOKAHEAD_GAIN_S))
    rows = []
    for seed in seeds:
        for name, model in models.items():
            config = _full_gain(variant_config(base, Variant(name, model)))
            collector = RecordCollector()

            def factory(planner_bus, vehicle_bus, clock, config=config, collector=collector):
                return build_gateway(config, planner_bus=planner_bus, vehicle_bus=vehicle_bus, clock=clock,
                                     telemetry=collector)

            settings = settings_from_config(config_path, seed=seed, model="st", params=params)
            result = run_lockstep(get_scenario(SCENARIO), settings, gateway_factory=factory)
            metrics = run_metrics(result, collector.records)
            rows.append(ClosedLoopRow(name, seed, metrics.max_abs_lateral_error_m, metrics.rms_lateral_error_m,
                                      metrics.rms_sw_rate_rad_s, bool(getattr(result, "completed", True))))
            if progress is not None:
                progress.update(1)
    return rows
