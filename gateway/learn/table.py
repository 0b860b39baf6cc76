"""The aligned dataset: one row per period T, every column the latest value at that instant (SI).

Alignment is latest-value sampling, the same thing the gateway does every cycle: at grid time
t_k = t_0 + k·T (t_0 = the first planner command), each column holds the newest sample with receipt
time ≤ t_k. A row is `valid` only when every column has a sample no older than `max_age_s` — rows
across a gap in the log are kept but flagged, so windows never straddle a gap.

Table I's candidate features and where they come from (SI):

| Table I                        | column                         | source |
| ------------------------------ | ------------------------------ | ------ |
| velocity x                     | speed                          | SteeringReport.SPEED (km/h → m/s) |
| velocity y, z                  | — (not on CAN)                 | no DBW frame carries lateral/vertical velocity |
| angular velocity x, z          | roll_rate, yaw_rate            | GyroReport (rad/s); pitch rate is not on CAN |
| linear acceleration x, y, z    | accel_long, accel_lat, accel_vert | AccelReport (m/s²) |
| steering-wheel angle           | measured_angle                 | SteeringReport.ANGLE (deg → rad) |
| steering-wheel torque          | torque                         | SteeringReport.TORQUE (N·m) |
| wheel speeds FL FR RL RR       | wheel_speed_fl … rr            | WheelSpeedReport (rad/s) |
| turning radius                 | turning_radius_inv (1/R, 1/m)  | derived: yaw_rate / speed (0 below 0.5 m/s); 1/R because R is infinite on a straight |
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UserError
from ..model_meta import TURNING_RADIUS_MIN_SPEED_M_S
from .canlog import DecodedLog

# Columns of Table I that CAN carries here, in the paper's order.
CANDIDATE_FEATURES = (
    "measured_angle", "speed", "torque", "turning_radius_inv",
    "accel_long", "accel_lat", "accel_vert",
    "roll_rate", "yaw_rate",
    "wheel_speed_fr", "wheel_speed_fl", "wheel_speed_rr", "wheel_speed_rl",
)
NOT_ON_CAN = ("velocity_y", "velocity_z", "pitch_rate")
DEFAULT_PERIOD_S = 0.05
DEFAULT_MAX_AGE_S = 0.15       # three periods of the slowest report at 20 Hz … 50 Hz with margin


@dataclass
class AlignedTable:
    """Columns of equal length; `segment` numbers the source log, `valid` flags fresh rows."""

    period_s: float
    columns: dict[str, np.ndarray]
    sources: list[str] = field(default_factory=list)
    info: dict = field(default_factory=dict)

    @property
    def n_rows(self) -> int:
        return int(self.columns["t"].shape[0])

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.columns[name]
        except KeyError:
            raise UserError(f"dataset has no column '{name}' (has: {', '.join(sorted(self.columns))})") from None

    def save_npz(self, path: str | Path) -> None:
        meta = {"period_s": self.period_s, "sources": self.sources, "info": self.info}
        arrays: dict[str, Any] = {"__meta__": np.array(json.dumps(meta)), **self.columns}
        np.savez_compressed(path, **arrays)

    def save_csv(self, path: str | Path) -> None:
        names = list(self.columns)
        data = np.column_stack([self.columns[n].astype(float) for n in names])
        np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.9g")

    @classmethod
    def load_npz(cls, path: str | Path) -> AlignedTable:
        path = Path(path)
        if path.is_file() and not zipfile.is_zipfile(path):
            raise UserError(f"{path}: not a dbw-gateway dataset (an .npz from `dbw-gateway dataset LOG ... -o "
                            f"DATASET.npz`; a CAN log goes there first)")
        try:
            with np.load(path, allow_pickle=False) as data:
                meta = json.loads(str(data["__meta__"]))
                columns = {k: data[k] for k in data.files if k != "__meta__"}
        except FileNotFoundError:
            raise UserError(f"{path}: dataset file not found") from None
        except (OSError, ValueError, KeyError) as exc:
            raise UserError(f"{path}: not a dbw-gateway dataset (.npz from `dbw-gateway dataset`): "
                            f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
        for required in ("t", "segment", "valid", "command_in", "measured_angle"):
            if required not in columns:
                raise UserError(f"{path}: dataset lacks column '{required}'")
        return cls(period_s=float(meta["period_s"]), columns=columns, sources=meta.get("sources", []),
                   info=meta.get("info", {}))




def align(log: DecodedLog, period_s: float = DEFAULT_PERIOD_S,
          max_age_s: float = DEFAULT_MAX_AGE_S) -> dict[str, np.ndarray]:
    """Latest-value sampling of every role on the grid t_0 + k·T, plus the derived columns."""
    if not period_s > 0:
        raise UserError(f"period must be > 0 s, got {period_s}")
    command = log.series["command_in"]
    start = command.t[0]
    stop = min(s.t[-1] for s in log.series.values())
    if stop <= start:
        raise UserError(f"{log.path}: signals do not overlap in time (command starts at {start:.3f} s, "
                        f"a signal ends at {stop:.3f} s)")
    # 1 µs tolerance: a frame stamped at the grid instant belongs to that row
    grid = start + np.arange(int(np.floor((stop - start) / period_s + 1e-9)) + 1) * period_s
    columns: dict[str, np.ndarray] = {"t": grid}
    valid = np.ones(grid.shape[0], dtype=bool)
    for role, series in log.series.items():
        index = np.searchsorted(series.t, grid + 1e-6, side="right") - 1
        present = index >= 0
        safe = np.clip(index, 0, None)
        age = np.where(present, grid - series.t[safe], np.inf)
        valid &= present & (age <= max_age_s)
        columns[role] = np.where(present, series.value[safe], np.nan)
    columns["error_in"] = columns["command_in"] - columns["measured_angle"]
    if "yaw_rate" in columns and "speed" in columns:
        speed = columns["speed"]
        with np.errstate(divide="ignore", invalid="ignore"):
            columns["turning_radius_inv"] = np.where(np.abs(speed) >= TURNING_RADIUS_MIN_SPEED_M_S,
                                                     columns["yaw_rate"] / speed, 0.0)
    columns["valid"] = valid
    return columns


def build_table(logs: list[DecodedLog], period_s: float = DEFAULT_PERIOD_S,
                max_age_s: float = DEFAULT_MAX_AGE_S) -> AlignedTable:
    """Align each log and stack them; `segment` is the log's index so windows never cross logs."""
    if not logs:
        raise UserError("no logs given")
    parts = []
    for index, log in enumerate(logs):
        columns = align(log, period_s, max_age_s)
        columns["segment"] = np.full(columns["t"].shape[0], index, dtype=np.int32)
        parts.append(columns)
    names = list(parts[0])
    for log, part in zip(logs, parts, strict=True):
        if list(part) != names:
            raise UserError(f"{log.path}: has columns {sorted(part)}, the first log {sorted(names)}")
    stacked = {n: np.concatenate([p[n] for p in parts]) for n in names}
    info = {
        "rows": int(stacked["t"].shape[0]),
        "valid_rows": int(stacked["valid"].sum()),
        "max_age_s": max_age_s,
        "alignment": "latest value with receipt time <= t_0 + k*T, t_0 = first command_in frame",
        "not_on_can": list(NOT_ON_CAN),
        "logs": [{"path": str(log.path), "frames": log.frames_total, "frames_used": log.frames_used,
                  "decode_errors": log.decode_errors, "channels": log.channels_seen, "notes": log.notes}
                 for log in logs],
    }
    return AlignedTable(period_s=period_s, columns=stacked, sources=[str(log.path) for log in logs], info=info)


def valid_runs(table: AlignedTable, min_rows: int = 1) -> list[slice]:
    """Contiguous stretches of valid rows within one segment (log), at least `min_rows` long."""
    valid = np.asarray(table["valid"], dtype=bool)
    segment = np.asarray(table["segment"])
    runs: list[slice] = []
    start = None
    for i in range(valid.shape[0] + 1):
        boundary = i == valid.shape[0] or not valid[i] or (start is not None and segment[i] != segment[start])
        if boundary:
            if start is not None and i - start >= min_rows:
                runs.append(slice(start, i))
            start = i if i < valid.shape[0] and valid[i] else None
        elif start is None:
            start = i
    return runs
