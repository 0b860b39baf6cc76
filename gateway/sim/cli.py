"""`dbw-gateway sim`: run a scenario in lockstep (fast, deterministic) or in real time on the config's buses.

    dbw-gateway sim --scenario rich --log data/rich.blf --trajectory data/rich.csv --seed 3
    dbw-gateway sim --config config/gateway.yaml --scenario dlc --realtime

Module level imports are standard library only: the simulator's libraries load inside `run`.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from ..errors import UserError

SCENARIO_NAMES = ("dlc", "straight", "uturn", "slopes", "rich")
# the world family (dbw_gateway.sim.world; repeated here so that --help needs no simulator import)
VEHICLE_NAMES = ("mkz", "escort", "bmw320i", "vanagon")
ACTUATOR_NAMES = ("delay", "eps", "hydraulic")
PLANNER_NAMES = ("pure_pursuit", "stanley")
COMMAND_RATES = (20, 50, 100)


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "sim", help="vehicle simulator on CAN (lockstep or real time)",
        description="Simulated Lincoln MKZ (CommonRoad dynamics, steering ECU, sensors) with a pure-pursuit "
                    "planner, on python-can buses. Lockstep (default) runs the real gateway loop "
                    "in-process on virtual buses; --realtime runs on the config's buses against "
                    "`dbw-gateway run`.")
    parser.add_argument("--config", type=Path, default=None,
                        help="gateway YAML: DBC, command roles and (with --realtime) the buses "
                             "(default: the embedded config/gateway.yaml, shipped in the package)")
    parser.add_argument("--scenario", choices=SCENARIO_NAMES, default="dlc",
                        help="course: dlc (ISO 3888-1 double lane change), straight, uturn, slopes, rich "
                             "(random curvature for training data); docs/simulator.md")
    parser.add_argument("--param", action="append", default=[], metavar="KEY=VALUE",
                        help="scenario parameter override, e.g. speed_kmh=40 (repeatable)")
    parser.add_argument("--seed", type=int, default=0, help="noise seed (same seed = same log)")
    parser.add_argument("--model", choices=("st", "mb"), default="st",
                        help="vehicle model: st single-track (fast), mb multi-body (cross-check)")
    parser.add_argument("--vehicle", choices=VEHICLE_NAMES, default="mkz",
                        help="car: mkz (Lincoln MKZ set) or CommonRoad's escort, bmw320i, vanagon")
    parser.add_argument("--actuator", choices=ACTUATOR_NAMES, default="delay",
                        help="steering actuator: delay (lag + rate limit + backlash), eps (angle-controlled "
                             "EPS position loop), hydraulic (slower, more friction); all after the delay --tau")
    parser.add_argument("--planner", choices=PLANNER_NAMES, default="pure_pursuit",
                        help="path tracker that sends the steering command u2")
    parser.add_argument("--setting", type=float, default=None, metavar="X",
                        help="the planner's family parameter: pure pursuit k (s), Stanley gain (1/s)")
    parser.add_argument("--command-hz", type=int, choices=COMMAND_RATES, default=20,
                        help="planner command rate (the plant steps at 100 Hz)")
    parser.add_argument("--publish-lateral-error", action="store_true",
                        help="the planner also sends PlannerStatus (its own lateral and heading error)")
    parser.add_argument("--lookahead-gain", type=float, default=None, metavar="S",
                        help="pure pursuit k in ld = ld0 + k·v (smaller = lightly damped); same as --setting")
    parser.add_argument("--tau", type=float, default=None, metavar="S",
                        help="actuator transport delay, s (default 0.2)")
    parser.add_argument("--log", type=Path, default=None,
                        help="CAN log, python-can format by suffix: .blf, .asc, candump .log, .trc, .csv, "
                             ".mf4 (needs asammdf)")
    parser.add_argument("--log-start", default="now", metavar="WHEN",
                        help="wall-clock time of the log's first frame: 'now', seconds since 1970 or an ISO "
                             "date (2026-12-15T08:00:00Z); frames are stamped WHEN + simulated time")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace existing --log/--trajectory/--plot files (default: refuse)")
    parser.add_argument("--trajectory", type=Path, default=None, help="ground-truth CSV")
    parser.add_argument("--plot", type=Path, default=None, help="figure of the run (.png, .pdf, .svg)")
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S simulated seconds")
    parser.add_argument("--realtime", action="store_true", help="wall-clock paced on the config's buses")
    parser.add_argument("--no-planner", action="store_true",
                        help="(real time) be the vehicle only: an external planner sends the commands")
    parser.add_argument("--gateway", choices=("passthrough", "config"), default="passthrough",
                        help="(lockstep) the gateway loop in between: passthrough (no model) or as configured")
    parser.add_argument("--publish-telemetry", action="store_true",
                        help="(lockstep) the gateway publishes its telemetry over Zenoh as the config's "
                             "telemetry section says (records come at simulation speed; a slow subscriber "
                             "sees the drops counted)")
    parser.set_defaults(func=run)
    return parser


def _parse_value(text: str):
    lowered = text.strip().lower()
    if lowered in ("none", "null"):
        return None
    if lowered in ("true", "false"):
        return lowered == "true"
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def _scenario_overrides(items: list[str], scenario: str) -> dict:
    """--param KEY=VALUE pairs, each checked against the scenario builder's own parameters (name and
    the type of its default), so a typo is one line naming the valid keys before anything runs."""
    import inspect

    from .scenarios import SCENARIOS

    known = {name: p.default for name, p in inspect.signature(SCENARIOS[scenario]).parameters.items()}
    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise UserError(f"--param {item!r}: expected KEY=VALUE")
        if key not in known:
            raise UserError(f"--param {key}: not a parameter of scenario {scenario} "
                            f"(known: {', '.join(f'{k}={v}' for k, v in known.items())})")
        value = _parse_value(text)
        default = known[key]
        numeric = default is None or (isinstance(default, (int, float)) and not isinstance(default, bool))
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        if numeric and not (number or (value is None and default is None)):
            raise UserError(f"--param {key}={text}: expected a number (default {default})")
        if number and not math.isfinite(float(value)):
            raise UserError(f"--param {key}={text}: expected a finite number")
        if isinstance(default, int) and not isinstance(default, bool) and isinstance(value, float):
            raise UserError(f"--param {key}={text}: expected a whole number (default {default})")
        out[key] = value
    return out


def run(args: argparse.Namespace) -> int:
    from .logs import parse_log_start
    from .runner import DEFAULT_CONFIG, run_lockstep, settings_from_config
    from .scenarios import get_scenario
    from .world import scenario_params, world_params

    config_path = args.config or DEFAULT_CONFIG
    if not Path(config_path).exists():
        raise UserError(f"{config_path}: config file not found")
    overrides = {**scenario_params(args.vehicle, args.scenario), **_scenario_overrides(args.param, args.scenario)}
    scenario = get_scenario(args.scenario, **overrides)
    check_outputs(args)
    log_start_s = parse_log_start(args.log_start)
    setting = args.setting
    if args.lookahead_gain is not None:
        if args.planner != "pure_pursuit":
            raise UserError(f"--lookahead-gain is pure pursuit's; for --planner {args.planner} use --setting")
        if setting is not None and setting != args.lookahead_gain:
            raise UserError("--lookahead-gain and --setting disagree; give one")
        if not (math.isfinite(args.lookahead_gain) and args.lookahead_gain >= 0):
            raise UserError(f"--lookahead-gain must be >= 0, got {args.lookahead_gain}")
        setting = args.lookahead_gain
    if setting is not None and not (math.isfinite(setting) and setting >= 0):
        raise UserError(f"--setting must be >= 0, got {setting}")
    if args.tau is not None and not (math.isfinite(args.tau) and 0 < args.tau <= 2.0):
        raise UserError(f"--tau must be in (0, 2] s, got {args.tau}")
    params = world_params(vehicle=args.vehicle, actuator=args.actuator, planner=args.planner, setting=setting,
                          command_hz=float(args.command_hz), delay_s=0.2 if args.tau is None else args.tau,
                          publish_lateral_error=args.publish_lateral_error)
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise UserError(f"--duration must be > 0, got {args.duration}")
    settings = settings_from_config(config_path, seed=args.seed, model=args.model, params=params,
                                    max_duration_s=args.duration,
                                    planner_silent_after_s=0.0 if args.no_planner else None)
    if args.realtime:
        result = _run_realtime(config_path, scenario, settings, args, log_start_s)
    else:
        if args.no_planner:
            raise UserError("--no-planner needs --realtime (in lockstep there is no one else to steer)")
        publishers: list = []
        factory = None
        if args.gateway == "config" or args.publish_telemetry:
            factory = _configured_gateway_factory(config_path, model=args.gateway == "config",
                                                  publishers=publishers if args.publish_telemetry else None)
        try:
            result = run_lockstep(scenario, settings, gateway_factory=factory, log_path=args.log,
                                  trajectory_path=args.trajectory, log_start_s=log_start_s)
        finally:
            for publisher in publishers:
                publisher.close()
    if args.plot is not None:
        from .plot import plot_run

        plot_run(result, args.plot)
    print(json.dumps(_summary(result), sort_keys=True))
    return 0


def _configured_gateway_factory(config_path: Path, model: bool = True, publishers: list | None = None):
    """The gateway of the config (`model`: with its model, else pass-through); with `publishers`, its
    telemetry publisher too (appended there, for the caller to close after the run)."""
    from ..config import load_config
    from .runner import lockstep_gateway

    config = load_config(config_path, validate_model=model)
    if publishers is not None:
        if not config.telemetry.enabled:
            raise UserError(f"{config_path}: --publish-telemetry, but telemetry.enabled is false")
        from ..telemetry.zenoh_session import zenoh_config

        telemetry = config.telemetry
        zenoh_config(telemetry.mode, telemetry.listen, telemetry.connect, telemetry.multicast_scouting,
                     telemetry.zenoh_config)     # a bad endpoint or file fails before the run

    def factory(planner_bus, vehicle_bus, clock):
        gateway = lockstep_gateway(config, planner_bus, vehicle_bus, clock)
        if publishers is not None:
            from ..telemetry.publisher import make_telemetry

            publisher = make_telemetry(config.telemetry, status_provider=gateway.status)
            publishers.append(publisher)
            gateway.telemetry = publisher
        return gateway

    return factory


def check_outputs(args: argparse.Namespace) -> None:
    """Every output path is checked before the run: folder present, suffix known, no silent overwrite."""
    from ..outputs import check_figure, check_output
    from .logs import check_log_suffix

    if args.log is not None:
        check_log_suffix(args.log)
    for option, path in (("--log", args.log), ("--trajectory", args.trajectory), ("--plot", args.plot)):
        check_output(path, args.overwrite, option)
    check_figure(args.plot, "--plot")


def _run_realtime(config_path: Path, scenario, settings, args, log_start_s: float):
    from ..config import load_config
    from ..wiring import buses_until_sigterm
    from .realtime import run_realtime

    config = load_config(config_path, validate_model=False)
    with buses_until_sigterm(config) as (planner_bus, vehicle_bus, stop):
        return run_realtime(scenario, settings, planner_bus, vehicle_bus, log_path=args.log,
                            trajectory_path=args.trajectory, stop=stop, log_start_s=log_start_s)


def _summary(result) -> dict:
    import numpy as np

    enabled = result.ecu_enabled
    p = result.settings.params
    return {"scenario": result.scenario.name, "completed": bool(result.completed),
            "vehicle": p.vehicle.name, "actuator": p.ecu.actuator, "planner": p.planner.kind,
            "delay_s": p.ecu.tau_s, "command_hz": round(1.0 / p.planner.period_s, 3),
            "sim_time_s": round(result.duration_s, 3), "wall_time_s": round(result.wall_time_s, 3),
            "realtime_factor": round(result.realtime_factor, 2),
            "max_abs_lateral_error_m": round(result.max_abs_lateral_error, 4),
            "rms_lateral_error_m": round(float(np.sqrt(np.mean(result.lateral_error ** 2))), 4),
            "lane_violations": len(result.lane_violations()),
            "ecu_engaged_share": round(float(np.mean(enabled)), 4), "frames": result.frames}
