"""The part of the gateway's YAML config the offline tools need: buses, DBC and the role map.

The offline commands read the same file as the daemon (one file describes one car set-up), through
`dbw_gateway.config.load_config(validate_model=False)`: the same strict validation, but no model is
needed yet (the model is what the pipeline makes).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cantools

from ..errors import UserError

BUS_NAMES = ("planner", "vehicle")

# Log channel convention of `dbw-gateway record`, of the simulator's logs (dbw_gateway.sim.logs) and what
# `dbw-gateway dataset` expects by default: the vehicle bus is logged as channel 0, the planner bus as
# channel 1 (BLF/ASC store them as 1 and 2, candump as "can0"/"can1"; can.LogReader gives back 0 and 1).
# A shared bus (planner and ECU on one bus) is logged once, as channel 0.
DEFAULT_LOG_CHANNELS = {"vehicle": 0, "planner": 1}


@dataclass(frozen=True)
class RoleSignal:
    message: str
    signal: str


@dataclass(frozen=True)
class LearnConfig:
    path: Path
    buses: dict[str, dict]            # bus name -> python-can kwargs (interface, channel, …)
    dbc_path: Path
    roles: dict[str, RoleSignal]
    shared_bus: bool
    database: cantools.database.can.Database

    def load_dbc(self) -> cantools.database.can.Database:
        return self.database


def load_learn_config(path: str | Path) -> LearnConfig:
    """Buses, DBC and roles of the gateway config at `path` (UserError naming the key on any problem)."""
    from ..config import load_config

    config = load_config(path, validate_model=False)
    roles = {name: RoleSignal(rs.message, rs.signal) for name, rs in config.roles.items()}
    for required in ("command_in", "measured_angle"):
        if required not in roles:
            raise UserError(f"{path}: key 'roles.{required}' is required by the learning pipeline")
    return LearnConfig(path=Path(path), buses={"planner": config.planner_bus.kwargs(),
                                               "vehicle": config.vehicle_bus.kwargs()},
                       dbc_path=config.dbc_path, roles=roles, shared_bus=config.shared_bus,
                       database=config.database)
