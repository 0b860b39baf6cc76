"""Path-tracking planners, delay-naive on purpose: pure pursuit (ld = ld0 + k·v) and Stanley.

Neither knows the actuator delay. Pure pursuit with a short look-ahead (small k) is lightly damped
under the 0.2 s delay, with a long one well damped; Stanley (δ = ψe + atan(k·e / (k_soft + v)) at the
front axle, Hoffmann et al. 2007) is lightly damped at a high gain k and well damped at a low one.
Those families are what the evaluation sweeps (`dbw_gateway.sim.world.planner_family`).
"""

from __future__ import annotations

import math

import can

from .frames import SimCodec
from .params import PlannerParams, VehicleParams
from .path import ReferencePath


class PurePursuit:
    """Steering-wheel angle command u2 from the rear-axle pose (as from GNSS/INS) and speed."""

    def __init__(self, path: ReferencePath, params: PlannerParams, vehicle: VehicleParams) -> None:
        self.path = path
        self.params = params
        self.vehicle = vehicle
        self._hint = 0

    def lookahead(self, speed: float) -> float:
        return self.params.lookahead_base_m + self.params.lookahead_gain_s * max(speed, 0.0)

    def command(self, x_cg: float, y_cg: float, yaw: float, speed: float, yaw_rate: float = 0.0) -> float:
        """u2 in rad of steering-wheel angle, within the wheel's range (`yaw_rate` unused)."""
        del yaw_rate
        v = self.vehicle
        rx = x_cg - v.lr * math.cos(yaw)
        ry = y_cg - v.lr * math.sin(yaw)
        self._hint, _, _ = self.path.project(rx, ry, self._hint)
        ld = self.lookahead(speed)
        tx, ty = self.path.lookahead_point(rx, ry, self._hint, ld)
        alpha = math.atan2(ty - ry, tx - rx) - yaw
        dist = max(math.hypot(tx - rx, ty - ry), 1e-3)
        road_angle = math.atan2(2.0 * v.wheelbase_m * math.sin(alpha), dist)
        road_angle = max(-v.road_angle_max_rad, min(v.road_angle_max_rad, road_angle))
        return road_angle * v.steer_ratio


class Stanley:
    """Stanley steering law at the front axle: δ = ψe + atan(k·e / (k_soft + v)), then u2 = ratio·δ.

    ψe = path heading − yaw at the front axle's nearest path point; e = the front axle's cross-track
    error with the sign that steers back to the path (our lateral error is + to the left, so e = −e_lat).
    """

    def __init__(self, path: ReferencePath, params: PlannerParams, vehicle: VehicleParams) -> None:
        if params.stanley_gain < 0 or params.stanley_softening_m_s <= 0:
            raise ValueError("Stanley needs gain >= 0 and softening speed > 0")
        self.path = path
        self.params = params
        self.vehicle = vehicle
        self._hint = 0

    def road_angle(self, heading_error: float, lateral_error: float, speed: float,
                   yaw_rate_error: float = 0.0) -> float:
        """The steering law (front-axle heading error yaw − path, lateral error + = left, yaw rate − path's)."""
        p = self.params
        cross = math.atan2(p.stanley_gain * -lateral_error, p.stanley_softening_m_s + max(speed, 0.0))
        return -heading_error + cross - p.stanley_yaw_damping_s * yaw_rate_error

    def command(self, x_cg: float, y_cg: float, yaw: float, speed: float, yaw_rate: float = 0.0) -> float:
        """u2 in rad of steering-wheel angle, within the wheel's range."""
        v = self.vehicle
        fx = x_cg + v.lf * math.cos(yaw)
        fy = y_cg + v.lf * math.sin(yaw)
        self._hint, _, lateral = self.path.project(fx, fy, self._hint)
        heading = self.path.heading_error(self._hint, yaw)
        path_yaw_rate = max(speed, 0.0) * self.path.curvature_at(self._hint)
        road_angle = self.road_angle(heading, lateral, speed, yaw_rate - path_yaw_rate)
        road_angle = max(-v.road_angle_max_rad, min(v.road_angle_max_rad, road_angle))
        return road_angle * v.steer_ratio


PLANNER_KINDS = ("pure_pursuit", "stanley")


def make_controller(path: ReferencePath, params: PlannerParams, vehicle: VehicleParams) -> PurePursuit | Stanley:
    """The planner `params.kind` names."""
    if params.kind == "pure_pursuit":
        return PurePursuit(path, params, vehicle)
    if params.kind == "stanley":
        return Stanley(path, params, vehicle)
    raise ValueError(f"planner {params.kind!r} unknown (known: {', '.join(PLANNER_KINDS)})")


class PlannerNode:
    """Turns u2 into the command_in frame: EN = 1, COUNT rolling +1 per frame, SVEL from the params.

    With `publish_lateral_error` it also sends PlannerStatus each cycle: its own lateral error (CG,
    + = left of the path) and heading error (yaw − path heading), from the pose it steers with.
    """

    def __init__(self, controller: PurePursuit | Stanley, codec: SimCodec,
                 path: ReferencePath | None = None) -> None:
        self.controller = controller
        self.codec = codec
        self.path = path if path is not None else controller.path
        self.publish_status = controller.params.publish_lateral_error
        if self.publish_status and codec.planner_status is None:
            raise ValueError("publish_lateral_error needs message PlannerStatus in the DBC")
        self.status_count = 0
        self._status_hint = 0
        self.count = 0
        self.enabled = True
        self.svel = math.radians(controller.params.svel_deg_s)
        self.last_command = 0.0
        self._signals = set(codec.command_in.specs)

    def frame(self, now: float, x_cg: float, y_cg: float, yaw: float, speed: float,
              yaw_rate: float = 0.0) -> can.Message:
        u2 = self.controller.command(x_cg, y_cg, yaw, speed, yaw_rate)
        self.last_command = u2
        values = {self.codec.command_in_signal: u2, "EN": 1.0 if self.enabled else 0.0,
                  "COUNT": float(self.count), "SVEL": self.svel}
        values = {k: v for k, v in values.items() if k in self._signals}
        self.count = (self.count + 1) % 256
        return self.codec.command_in.frame(values, now)

    def status_frame(self, now: float, x_cg: float, y_cg: float, yaw: float) -> can.Message:
        """PlannerStatus: LAT_ERR (m), HEADING_ERR (rad), COUNT rolling (contract B)."""
        codec = self.codec.planner_status
        assert codec is not None
        self._status_hint, _, lateral = self.path.project(x_cg, y_cg, self._status_hint)
        heading = self.path.heading_error(self._status_hint, yaw)
        values = {"LAT_ERR": lateral, "HEADING_ERR": heading, "COUNT": float(self.status_count)}
        self.status_count = (self.status_count + 1) % 256
        return codec.frame(values, now)
