"""The gateways `evaluate family` compares, per car: the shipped default and the one calibrated on that car.

Each car gets its own gateway config (the shipped config with that car's wheelbase, steer ratio and
|u| cap from `gateway_vehicle_settings`, contract A), written to the campaign's work folder, once
without and once with the optional `planner_lateral_error` role (the planner's PlannerStatus
frame, contract B). The calibrated gateway (contract E, issue 11 item 7) is fitted per plant = car ×
actuator × delay: shadow-mode drives on roads that no evaluation scenario uses are recorded through
the real gateway, `dbw_gateway.learn.calibrate.calibrate` fits a model to them and chooses it by its
closed-loop estimate on the simulator with the actuator fitted to those logs (tuning seeds, as on a
car: the family's plant itself is not consulted), and the result is cached in the work folder (a later
run with the same inputs reuses it).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import yaml

from ..errors import UserError
from .runner import Case, Variant

LATERAL_ERROR_ROLE = "planner_lateral_error"
# Contract B: the planner's own lateral error on CAN.
LATERAL_ERROR_SIGNAL = {"message": "PlannerStatus", "signal": "LAT_ERR"}
# Calibration drives: the rich-excitation road from these road seeds (not the evaluation roads 21-25,
# not the warm-up road 41, not the training roads 11-14), driven in shadow mode with the planner's
# default setting at 20 Hz; about 6 × 110 s of aligned data. Six, not three: on the delay plants three
# drives (320 s) gave TDNNs of held-out CE 0.87-0.90 that drove the DLC estimate no better than the
# shipped model; six (660 s) gave CE 0.92-0.93 and a better estimate (escort, tuning seeds 101-102:
# mean max |e| 0.120 against 0.133 m, the shipped model 0.132 m), for about 40 s more recording a plant.
CALIBRATION_ROAD_SEEDS = (31, 32, 33, 34, 35, 36)
CALIBRATION_ROAD_DURATION_S = 80.0
CALIBRATION_SEED = 901
# Fewer random starts than the command's default 10: 36 plants are fitted in one campaign.
CALIBRATION_STARTS = 3
# `calibrate` chooses its model by the closed-loop estimate (what a team would run on its car); with it
# off, held-out CE chose the linear model, which drives the paper's case worse than the TDNN.
CALIBRATION_SIM_CHECK = True


def _abs(base: Path, value: str) -> str:
    path = Path(value)
    return str(path if path.is_absolute() else (base / path).resolve())


def write_vehicle_config(source: Path, out_path: Path, vehicle: str, *, lateral_error: bool) -> Path:
    """`source` with the car's vehicle settings (and the lateral-error role), paths made absolute."""
    data = yaml.safe_load(source.read_text())
    base = source.resolve().parent
    data["dbc"] = _abs(base, data["dbc"])
    if data.get("model") and data["model"].get("path"):
        data["model"]["path"] = _abs(base, data["model"]["path"])
    settings = vehicle_settings(vehicle, data)
    data.setdefault("vehicle", {})
    data["vehicle"]["wheelbase_m"] = float(settings["wheelbase_m"])
    data["vehicle"]["steer_ratio"] = float(settings["steer_ratio"])
    data.setdefault("limits", {})["max_command_deg"] = float(settings["sw_angle_max_deg"])
    state = data.get("state")
    if isinstance(state, dict) and "path" in state:
        state["path"] = None      # contract D: keep the state in memory, never in /var/lib
    roles = data.setdefault("roles", {})
    roles.pop(LATERAL_ERROR_ROLE, None)
    if lateral_error:
        roles[LATERAL_ERROR_ROLE] = dict(LATERAL_ERROR_SIGNAL)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(yaml.safe_dump(data, sort_keys=False))
    return out_path


def vehicle_settings(vehicle: str, data: dict) -> dict:
    """The car's gateway settings (contract A); today's car keeps the config's own while world.py is missing."""
    try:
        from ..sim.world import gateway_vehicle_settings
    except ImportError:
        if vehicle != "mkz":
            raise
        return {"wheelbase_m": data["vehicle"]["wheelbase_m"], "steer_ratio": data["vehicle"]["steer_ratio"],
                "sw_angle_max_deg": data["limits"]["max_command_deg"]}
    return dict(gateway_vehicle_settings(vehicle))


def lateral_error_supported() -> bool:
    """Whether this checkout's config knows the optional role (core adds it, contract B)."""
    from .. import config

    return LATERAL_ERROR_ROLE in getattr(config, "KNOWN_ROLES", ())


@dataclass(frozen=True)
class Calibration:
    """A model fitted to one plant's shadow-mode logs."""

    key: tuple[str, str, float]
    model_path: str
    config_path: str
    report_path: str
    tau_s: float
    chosen: str
    failed: str = ""            # why `calibrate` refused this plant's logs ("" = it did not)


def calibration_dir(work: Path, key: tuple[str, str, float]) -> Path:
    vehicle, actuator, delay = key
    return work / "calibrations" / f"{vehicle}-{actuator}-tau{delay:g}"


@dataclass(frozen=True)
class CalibrationTask:
    key: tuple[str, str, float]
    work: str
    source_config: str          # the car's gateway config (shipped model) the calibration starts from
    shipped_model: str          # the model that runs in shadow mode while the drives are recorded


def calibrate_plant(task: CalibrationTask) -> Calibration:
    """Record shadow-mode drives on the plant and calibrate (cached: an existing result is reused)."""
    from .runner import config_for

    folder = calibration_dir(Path(task.work), task.key)
    done = folder / "calibration.json"
    if done.is_file():
        data = json.loads(done.read_text())
        if data.get("inputs") == _inputs(task):
            r = data["result"]
            return Calibration(key=(str(r["key"][0]), str(r["key"][1]), float(r["key"][2])),
                               model_path=r["model_path"], config_path=r["config_path"],
                               report_path=r["report_path"], tau_s=float(r["tau_s"]), chosen=str(r["chosen"]),
                               failed=str(r.get("failed", "")))
    try:
        from ..learn.calibrate import calibrate
    except ImportError:
        raise UserError("evaluate family: the calibrated gateway needs gateway/learn/calibrate.py "
                        "(`--gateways shipped` runs without it)") from None
    config_path = Path(task.source_config)
    config = config_for(shadow_variant(config_path, Path(task.shipped_model)), config_path, None)
    folder.mkdir(parents=True, exist_ok=True)
    logs = _record(task, folder, config, config_path)
    try:
        result = calibrate(logs, config_path, folder / "out", starts=CALIBRATION_STARTS, progress=False,
                           sim_check=CALIBRATION_SIM_CHECK)
    except UserError as exc:   # the logs do not allow a calibration: the plant has no calibrated gateway
        cal = Calibration(key=task.key, model_path="", config_path="", report_path="", tau_s=math.nan, chosen="",
                          failed=str(exc))
        done.write_text(json.dumps({"inputs": _inputs(task), "result": cal.__dict__}, indent=2))
        return cal
    cal = Calibration(key=task.key, model_path=str(result.model_path), config_path=str(result.config_path),
                      report_path=str(result.report_path), tau_s=float(result.tau_s), chosen=str(result.chosen))
    done.write_text(json.dumps({"inputs": _inputs(task), "result": cal.__dict__}, indent=2))
    return cal


def _record(task: CalibrationTask, folder: Path, config, config_path: Path) -> list[Path]:
    """The plant's shadow-mode drives (kept: a calibration with other settings reuses the same drives)."""
    from ..sim.runner import lockstep_gateway, run_lockstep
    from .runner import sim_inputs

    vehicle, actuator, delay = task.key
    logs = [folder / f"shadow-road{road}.blf" for road in CALIBRATION_ROAD_SEEDS]
    done = folder / "recording.json"
    if drives_recorded(task, folder):
        return logs
    for road in CALIBRATION_ROAD_SEEDS:
        case = Case(scenario="rich", road_seed=road, duration_s=CALIBRATION_ROAD_DURATION_S, vehicle=vehicle,
                    actuator=actuator, delay_s=delay, seed=CALIBRATION_SEED + road, planner="pure_pursuit",
                    command_hz=20.0, setting=None)
        scenario, settings = sim_inputs(case, config_path)
        log = folder / f"shadow-road{road}.blf"

        def factory(planner_bus, vehicle_bus, clock, config=config):
            return lockstep_gateway(config, planner_bus, vehicle_bus, clock)

        run_lockstep(scenario, settings, gateway_factory=factory, log_path=log)
    done.write_text(json.dumps(_recording_inputs(task), indent=2))
    return logs


def drives_recorded(task: CalibrationTask, folder: Path) -> bool:
    """Whether `folder` holds every shadow-mode drive of `task`, recorded from the same inputs."""
    done = folder / "recording.json"
    logs = [folder / f"shadow-road{road}.blf" for road in CALIBRATION_ROAD_SEEDS]
    return done.is_file() and all(log.is_file() for log in logs) and \
        json.loads(done.read_text()) == _recording_inputs(task)


def _recording_inputs(task: CalibrationTask) -> dict:
    """What the shadow-mode drives depend on (not the calibration's own settings)."""
    return {"key": list(task.key), "roads": list(CALIBRATION_ROAD_SEEDS), "duration_s": CALIBRATION_ROAD_DURATION_S,
            "seed": CALIBRATION_SEED, "shipped_model": task.shipped_model,
            "source_config": Path(task.source_config).read_text()}


def _inputs(task: CalibrationTask) -> dict:
    """What the calibration depends on: the drives and its own settings."""
    return {**_recording_inputs(task), "starts": CALIBRATION_STARTS, "sim_check": CALIBRATION_SIM_CHECK}


def shadow_variant(config_path: Path, model_path: Path) -> Variant:
    """The shipped gateway in shadow mode (contract F) where this checkout has it, else pass-through.

    Shadow mode runs the model and logs the u1 it would send; the command goes out unchanged. Without
    it the recording is the same CAN traffic from a pass-through gateway.
    """
    from dataclasses import fields

    from ..config import CompensatorConfig

    if "mode" in {f.name for f in fields(CompensatorConfig)}:
        return Variant("shadow", model_path, config_path=config_path, compensator_overrides=(("mode", "shadow"),))
    return Variant("shadow", None, config_path=config_path)
