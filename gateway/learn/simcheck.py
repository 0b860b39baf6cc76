"""`calibrate`'s closed-loop estimate and the choice it makes: the ISO double lane change in the
simulator, with the steering actuator fitted to the logs, driven in pass-through, with the input
config's model and with every calibrated candidate (same seeds, planner and plant; the real gateway
loop in lockstep).

Why it chooses: held-out CE on pass-through logs does not rank predictors by what they do in closed
loop (on the delay plants the linear model wins CE, 0.953 against the TDNN's 0.88-0.90, and loses the
closed loop), so when this estimate runs, `calibrate` ships the candidate it drives best
(`closed_loop_choice`). The seeds are TUNING seeds (protocol.TUNING_SEEDS): a choice made on the
evaluation seeds would be scored on what chose it.

An estimate, not the evaluation: the simulated car is the simulator's (its vehicle dynamics, the
fitted delay and lag, the simulator's defaults for the rest of the actuator), the planner is pure
pursuit at the protocol's tuning-rule look-ahead, and the gain adaptation is off (g = 1: the full
correction, where the gateway's adaptation would start at g = 0 and raise it only as the loop shows it
helps). `dbw-gateway evaluate` is the judge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

from ..errors import UserError
from ..evaluate.protocol import RULE_LOOKAHEAD_GAIN_S, TUNING_SEEDS
from ..evaluate.verdict import DIVERGED_MAX_ERROR_M
from .actuator_fit import ActuatorFit

SCENARIO = "dlc"
LOOKAHEAD_GAIN_S = RULE_LOOKAHEAD_GAIN_S   # the tuning rule's look-ahead, the paper-like lightly damped case
SEEDS = TUNING_SEEDS[:2]                   # tuning seeds only: the estimate chooses the model
RATE_WORSE_FACTOR = 1.10                   # a candidate whose mean RMS steering-wheel rate is more than 10 %
                                           # above pass-through's is out (the family's "worse" verdict)
# A candidate that leaves the road on any seed of the estimate is out, whatever its cost: when every
# gateway diverges on the fitted plant, the estimate ranks failures and says nothing (the family's
# "diverged" verdict, gateway.evaluate.verdict).
ON_ROAD_MAX_ERROR_M = DIVERGED_MAX_ERROR_M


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
    from ..sim.params import EcuParams, PlannerParams, SimParams
    from ..sim.runner import lockstep_gateway, run_lockstep, settings_from_config
    from ..sim.scenarios import get_scenario

    if not seeds:
        raise UserError("closed-loop estimate: no seeds")
    not_tuning = sorted(set(seeds) - set(TUNING_SEEDS))
    if not_tuning:
        raise UserError(f"closed-loop estimate: seeds {not_tuning} are not tuning seeds "
                        f"({', '.join(map(str, TUNING_SEEDS))}); it chooses the model, so it must not see "
                        f"the evaluation or validation seeds")
    base = load_config(config_path, validate_model=False)
    defaults = SimParams()
    ecu = defaults.ecu if isinstance(defaults.ecu, EcuParams) else EcuParams()
    planner = defaults.planner if isinstance(defaults.planner, PlannerParams) else PlannerParams()
    params = replace(defaults, ecu=replace(ecu, tau_s=fit.delay_s, lag_s=fit.lag_s, rate_max_rad_s=fit.rate_limit_rad_s),
                     planner=replace(planner, lookahead_gain_s=LOOKAHEAD_GAIN_S))
    rows = []
    for seed in seeds:
        for name, model in models.items():
            config = _full_gain(variant_config(base, Variant(name, model)))
            collector = RecordCollector()

            def factory(planner_bus, vehicle_bus, clock, config=config, collector=collector):
                return lockstep_gateway(config, planner_bus, vehicle_bus, clock, telemetry=collector)

            settings = settings_from_config(config_path, seed=seed, model="st", params=params)
            result = run_lockstep(get_scenario(SCENARIO), settings, gateway_factory=factory)
            metrics = run_metrics(result, collector.records)
            rows.append(ClosedLoopRow(name, seed, metrics.max_abs_lateral_error_m, metrics.rms_lateral_error_m,
                                      metrics.rms_sw_rate_rad_s, bool(getattr(result, "completed", True))))
            if progress is not None:
                progress.update(1)
    return rows


@dataclass(frozen=True)
class ClosedLoopScore:
    """One variant over the seeds: what the choice compares."""

    variant: str
    mean_max_abs_lateral_error_m: float
    mean_rms_sw_rate_rad_s: float
    cost: float                 # mean over seeds of (max |e| / pass-through's + RMS rate / pass-through's) / 2
    completed: bool             # on every seed
    eligible: bool              # completed and on the road every seed, the rate within RATE_WORSE_FACTOR

    def to_dict(self) -> dict:
        return dict(self.__dict__)


def score_variants(rows: list[dict], original: str = "original") -> dict[str, ClosedLoopScore]:
    """Per variant (rows: `ClosedLoopRow.to_dict()`, pass-through named `original` on every seed): the
    means and the cost, both of the paper's figures relative to pass-through on the same seed, weighted
    equally (1 = pass-through; the paper's case, +44.4 % and +26.7 %, is 0.64)."""
    base = {r["seed"]: r for r in rows if r["variant"] == original}
    if not base:
        raise ValueError(f"score_variants: no {original!r} rows to compare with")
    scores = {}
    for name in dict.fromkeys(r["variant"] for r in rows):
        own = [r for r in rows if r["variant"] == name]
        e = sum(r["max_abs_lateral_error_m"] for r in own) / len(own)
        rate = sum(r["rms_sw_rate_rad_s"] for r in own) / len(own)
        cost = sum(0.5 * (r["max_abs_lateral_error_m"] / base[r["seed"]]["max_abs_lateral_error_m"]
                          + r["rms_sw_rate_rad_s"] / base[r["seed"]]["rms_sw_rate_rad_s"]) for r in own) / len(own)
        rate_cap = RATE_WORSE_FACTOR * sum(base[r["seed"]]["rms_sw_rate_rad_s"] for r in own) / len(own)
        done = all(r["completed"] for r in own)
        on_road = all(r["max_abs_lateral_error_m"] <= ON_ROAD_MAX_ERROR_M for r in own)
        scores[name] = ClosedLoopScore(name, e, rate, cost, done,
                                       done and on_road and math.isfinite(cost) and rate <= rate_cap)
    return scores


def closed_loop_choice(scores: dict[str, ClosedLoopScore], candidates: list[str]) -> str | None:
    """The eligible candidate (completed and on the road on every seed, RMS rate at most 10 % above
    pass-through) with the
    smallest cost: max error and steering activity both count, as in the paper's two figures; None when
    none is eligible (the caller falls back to CE)."""
    eligible = [scores[name] for name in candidates if name in scores and scores[name].eligible]
    if not eligible:
        return None
    return min(eligible, key=lambda s: (s.cost, s.mean_max_abs_lateral_error_m)).variant
