"""The simulated world without I/O: planner, steering ECU, vehicle and sensors, stepped at `dt`.

Both runners (lockstep and real time) drive the same `Plant`: they ask it for the frames due at a
step, hand it the frames that arrived for the ECU, and advance it. It records the ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from ..resources import DEFAULT_DBC
from .ecu import SteeringEcu
from .frames import SimCodec
from .params import SimParams
from .planner import PlannerNode, make_controller
from .scenarios import Scenario
from .sensors import ReportSchedule, SensorSuite
from .vehicle import VehicleModel


@dataclass(frozen=True)
class SimSettings:
    """How to run a scenario. Same settings + same seed = same run, frame for frame."""

    seed: int = 0
    model: str = "st"                         # "st" single-track (fast) or "mb" multi-body
    dt_s: float = 0.01                        # plant step; reports and the planner run at multiples
    params: SimParams = field(default_factory=SimParams)
    dbc_path: Path = DEFAULT_DBC
    command_in: tuple[str, str] = ("SteeringCmd", "SCMD")     # role: planner's command (planner bus)
    command_out: tuple[str, str] = ("SteeringCmd", "SCMD")    # role: what the ECU obeys (vehicle bus)
    planner_silent_after_s: float | None = None   # planner stops sending (watchdog test)
    counter_frozen_after_s: float | None = None   # planner keeps sending the same COUNT
    planner_enable: bool = True                   # EN bit the planner sends
    shared_bus: bool = False                      # planner and ECU on one bus (distinct command IDs)
    config_path: Path | None = None               # gateway config these came from (default gateway)
    max_duration_s: float | None = None           # overrides the scenario's limit
    # End the run once the car is this far off the path (m): it has left the road, and on a car the
    # safety driver takes over there; None drives on to the scenario's end or time limit.
    stop_off_road_m: float | None = None


class Recorder:
    """Per-step ground truth in plain lists; `arrays()` turns them into numpy at the end."""

    FIELDS = ("t", "x", "y", "yaw", "speed", "s", "lateral_error", "heading_error", "u2", "u", "sw_angle_true",
              "sw_angle_measured", "road_angle", "yaw_rate", "lat_accel", "torque", "ecu_enabled",
              "ecu_timeout", "ecu_override", "grade", "applied_target")

    def __init__(self) -> None:
        self.columns: dict[str, list[float]] = {name: [] for name in self.FIELDS}
        self._append = [self.columns[name].append for name in self.FIELDS]

    def add(self, *values: float) -> None:
        for append, value in zip(self._append, values, strict=True):
            append(value)

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: np.asarray(values, dtype=float) for name, values in self.columns.items()}


class Plant:
    """Planner + ECU + vehicle + sensors for one scenario."""

    def __init__(self, scenario: Scenario, settings: SimSettings) -> None:
        self.scenario = scenario
        self.settings = settings
        p = settings.params
        self.dt = settings.dt_s
        self.codec = SimCodec(settings.dbc_path, settings.command_in, settings.command_out)
        seed_seq = np.random.SeedSequence(settings.seed)
        ecu_seed, sensor_seed = seed_seq.spawn(2)
        self.ecu = SteeringEcu(p.ecu, p.vehicle, np.random.default_rng(ecu_seed), self.dt, scenario.overrides)
        self.sensors = SensorSuite(p.sensors, self.codec, np.random.default_rng(sensor_seed))
        self.schedule = ReportSchedule(p.sensors, self.dt)
        self.vehicle = VehicleModel(p.vehicle, p.speed, settings.model)
        x, y, yaw, v = scenario.initial_pose()
        self.vehicle.reset(x, y, yaw, v)
        self.planner = PlannerNode(make_controller(scenario.path, p.planner, p.vehicle), self.codec)
        self.planner.enabled = settings.planner_enable
        self.planner_every = int(round(p.planner.period_s / self.dt))
        if self.planner_every < 1 or abs(self.planner_every * self.dt - p.planner.period_s) > 1e-9:
            raise ValueError(f"planner period {p.planner.period_s} s is not a multiple of dt {self.dt} s")
        self.step_index = 0
        self.now = 0.0
        self._path_hint = 0
        self.s = 0.0
        self.lateral_error = 0.0
        self.recorder = Recorder()
        self.max_duration = settings.max_duration_s or scenario.max_duration_s
        self.completed = False
        self.left_road = False            # stopped because |lateral error| > settings.stop_off_road_m
        self._stop_off_road_m = settings.stop_off_road_m
        self.frames_to_ecu = 0
        self._cmd_id = self.codec.command_out.frame_id
        self._cmd_decode = self.codec.command_out.decode
        self._cmd_signal = self.codec.command_out_signal
        self._update_path_state()
        self._record()

    # -- frames out ----------------------------------------------------------------------------
    def planner_frames(self) -> list[can.Message]:
        """The planner's command, if one is due at the current step."""
        if self.step_index % self.planner_every:
            return []
        st = self.settings
        if st.planner_silent_after_s is not None and self.now >= st.planner_silent_after_s:
            return []
        o = self.vehicle.out
        if st.counter_frozen_after_s is not None and self.now >= st.counter_frozen_after_s:
            self.planner.count = (self.planner.count - 1) % 256  # send the previous COUNT again
        frames = [self.planner.frame(self.now, o.x, o.y, o.yaw, o.speed, o.yaw_rate)]
        if self.planner.publish_status:
            frames.append(self.planner.status_frame(self.now, o.x, o.y, o.yaw))
        return frames

    def report_frames(self) -> list[can.Message]:
        """The reports due at the current step (sampled from the state at `now`)."""
        names = self.schedule.due(self.step_index)
        if not names:
            return []
        return self.sensors.frames(names, self.now, self.vehicle.out, self.ecu, self._grade)

    # -- frames in -----------------------------------------------------------------------------
    def on_vehicle_frame(self, msg: can.Message) -> bool:
        """A frame arrived on the vehicle bus; the ECU takes its command frame. True if it was one."""
        if msg.arbitration_id != self._cmd_id or msg.is_error_frame or msg.is_remote_frame:
            return False
        try:
            values = self._cmd_decode(bytes(msg.data))
        except Exception:  # a malformed frame is ignored by the ECU (counts as no command)
            return False
        self.frames_to_ecu += 1
        self.ecu.on_command(values[self._cmd_signal], values.get("EN", 0.0) >= 0.5,
                            int(round(values.get("COUNT", 0.0))), values.get("CLEAR", 0.0) >= 0.5,
                            values.get("SVEL", 0.0), self.now)
        return True

    # -- time ----------------------------------------------------------------------------------
    def advance(self) -> None:
        """One step: ECU then vehicle, from `now` to `now + dt`."""
        dt = self.dt
        self.step_index += 1
        self.now = self.step_index * dt
        self.ecu.step(self.now, self.vehicle.out.lat_accel)
        self.vehicle.step(self.ecu.road_angle, self.scenario.speed(self.s), self._grade, dt)
        self._update_path_state()
        self._record()
        if self.s >= self.scenario.end_s:
            self.completed = True
        elif self._stop_off_road_m is not None and abs(self.lateral_error) > self._stop_off_road_m:
            self.left_road = True

    @property
    def finished(self) -> bool:
        return self.completed or self.left_road or self.now >= self.max_duration - 1e-9

    def _update_path_state(self) -> None:
        o = self.vehicle.out
        self._path_hint, self.s, self.lateral_error = self.scenario.path.project(o.x, o.y, self._path_hint)
        self._grade = self.scenario.grade(self.s)

    def _record(self) -> None:
        o = self.vehicle.out
        e = self.ecu
        self.recorder.add(self.now, o.x, o.y, o.yaw, o.speed, self.s, self.lateral_error,
                          self.scenario.path.heading_error(self._path_hint, o.yaw),
                          self.planner.last_command, e.command, e.angle, e.measured, o.road_angle, o.yaw_rate,
                          o.lat_accel, e.torque, float(e.enabled), float(e.timeout), float(e.override),
                          self._grade, e.applied_target)


def body_corners(x: np.ndarray, y: np.ndarray, yaw: np.ndarray, length_front: float, length_rear: float,
                 half_width: float) -> np.ndarray:
    """(N, 4, 2) corners of the body rectangle: front-left, front-right, rear-right, rear-left."""
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.empty((len(x), 4, 2))
    for k, (dl, dw) in enumerate(((length_front, half_width), (length_front, -half_width),
                                  (-length_rear, -half_width), (-length_rear, half_width))):
        out[:, k, 0] = x + dl * c - dw * s
        out[:, k, 1] = y + dl * s + dw * c
    return out
