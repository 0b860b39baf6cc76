"""Where the identified delay's offset from τ comes from: each source switched on alone, measured.

    python -m dbw_gateway.sim.delay_sources [--scenario dlc] [--seed 0]

Runs the lockstep simulator through the real gateway loop (pass-through) once per variant, logs it,
and identifies the delay from the log as the learning pipeline does (command held at the steering
report times, `dbw_gateway.learn.delay`): cross-correlation peak and the Fig. 7 RMSE minimum on its 0.02 s
grid and on a 0.005 s grid. "ideal" switches off the ECU lag, backlash, disturbance and noise and runs
commands and steering reports at 100 Hz; each other variant adds one source back. Prints one JSON line
per variant (docs/simulator.md, "The identified delay's offset").
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
from pathlib import Path

import numpy as np

from .params import EcuParams, SimParams
from .world import world_params

VARIANTS = ("ideal", "ideal+lag", "ideal+backlash", "ideal+noise", "ideal+cmd20", "ideal+rep50",
            "ideal+cmd20+rep50", "default", "eps", "hydraulic")


def _noise(ecu: EcuParams, source: EcuParams) -> EcuParams:
    """`ecu` with the disturbance and noise levels of `source`."""
    return dataclasses.replace(ecu, disturbance_rad=source.disturbance_rad,
                               disturbance_per_lat_accel=source.disturbance_per_lat_accel,
                               noise_rad=source.noise_rad, torque_noise_nm=source.torque_noise_nm)


def variant_params(name: str) -> SimParams:
    """SimParams of one variant ("ideal", "ideal+<source>…", "default", "eps", "hydraulic")."""
    if name == "eps":
        return world_params(actuator="eps", setting=0.8)          # its well-damped look-ahead
    if name == "hydraulic":
        return world_params(actuator="hydraulic", setting=1.0)
    base = SimParams()
    if name == "default":
        return base
    parts = name.split("+")
    if parts[0] != "ideal":
        raise ValueError(f"variant {name!r} unknown (known: {', '.join(VARIANTS)})")
    quiet = EcuParams(disturbance_rad=0.0, disturbance_per_lat_accel=0.0, noise_rad=0.0, torque_noise_nm=0.0)
    ecu = _noise(dataclasses.replace(base.ecu, lag_s=0.0, backlash_rad=0.0), quiet)
    planner = dataclasses.replace(base.planner, period_s=0.01)
    sensors = dataclasses.replace(base.sensors, steering_period_s=0.01)
    for part in parts[1:]:
        if part == "lag":
            ecu = dataclasses.replace(ecu, lag_s=base.ecu.lag_s)
        elif part == "backlash":
            ecu = dataclasses.replace(ecu, backlash_rad=base.ecu.backlash_rad)
        elif part == "noise":
            ecu = _noise(ecu, base.ecu)
        elif part == "cmd20":
            planner = dataclasses.replace(planner, period_s=base.planner.period_s)
        elif part == "rep50":
            sensors = dataclasses.replace(sensors, steering_period_s=base.sensors.steering_period_s)
        else:
            raise ValueError(f"delay source {part!r} unknown (lag, backlash, noise, cmd20, rep50)")
    return dataclasses.replace(base, ecu=ecu, planner=planner, sensors=sensors)


def identify(log_path: Path, config_path: Path, report_period_s: float) -> dict[str, float]:
    """Delay estimates from a log: command held at the report times, as the learning pipeline reads it."""
    from ..learn.canlog import decode_log
    from ..learn.carconfig import load_learn_config
    from ..learn.delay import shift_rmse_curve, xcorr_delay

    decoded = decode_log(log_path, load_learn_config(config_path), roles=["command_in", "measured_angle"])
    command, angle = decoded.series["command_in"], decoded.series["measured_angle"]
    keep = angle.t >= command.t[0]
    t = angle.t[keep]
    index = np.searchsorted(command.t, t + 1e-9, side="right") - 1
    u, theta = command.value[index], angle.value[keep]
    xcorr = xcorr_delay(u, theta, report_period_s, max_delay_s=0.5)
    coarse = shift_rmse_curve(t, u, theta)
    fine = shift_rmse_curve(t, u, theta, shifts_s=np.arange(0, 81) * 0.005)
    return {"xcorr_s": round(float(xcorr.tau_s), 4), "xcorr_r": round(float(xcorr.confidence), 4),
            "rmse_min_grid_0.02_s": round(float(coarse.tau_s), 3),
            "rmse_min_grid_0.005_s": round(float(fine.tau_s), 3)}


def main(argv: list[str] | None = None) -> int:
    from .runner import DEFAULT_CONFIG, run_lockstep, settings_from_config
    from .scenarios import get_scenario

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="dlc")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--variants", default=",".join(VARIANTS))
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.variants.split(","):
            params = variant_params(name)
            log = Path(tmp) / f"{name}.log"
            settings = settings_from_config(DEFAULT_CONFIG, seed=args.seed, params=params)
            run_lockstep(get_scenario(args.scenario), settings, log_path=log)
            figures = identify(log, DEFAULT_CONFIG, params.sensors.steering_period_s)
            print(json.dumps({"scenario": args.scenario, "variant": name, "tau_s": params.ecu.tau_s, **figures}),
                  flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
