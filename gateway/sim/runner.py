"""Lockstep runner: the whole loop in one thread on python-can virtual buses, as fast as the CPU allows.

The buses are `LockstepBus` (gateway/sim/bus.py): python-can's VirtualBus, whose empty non-blocking
read returns at once; every frame still goes through python-can's send and receive.

Per plant step (dt = 10 ms): the planner sends its command (every T = 50 ms) on the planner bus →
`gateway.poll()` → the ECU reads the vehicle bus → ECU and vehicle advance → the sensors send the
reports due → `gateway.poll()` hands them to the gateway. The gateway is whatever
`gateway_factory(planner_bus, vehicle_bus, clock)` returns (the real `GatewayLoop` built by
`lockstep_gateway`, pass-through or compensated); `clock` is simulated time, so a run depends only on
its settings and seed. Each run gets its own virtual channel names, so runs in parallel threads or
processes never cross-talk.
"""

from __future__ import annotations

import itertools
import os
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import can
import numpy as np

from .. import resources
from .bus import LockstepBus
from .logs import PLANNER_CHANNEL, VEHICLE_CHANNEL, open_can_log, write_trajectory_csv
from .plant import Plant, SimSettings, body_corners
from .scenarios import Scenario

if TYPE_CHECKING:
    from ..config import GatewayConfig
    from ..loop import GatewayLoop, Telemetry


class PollableGateway(Protocol):
    def poll(self, timeout: float = 0.0, only: str | None = None) -> int:
        """Handle what waits on the buses; `only` ("planner" | "vehicle"): just the bus the runner
        has sent to (nothing can have arrived on the other)."""
        ...


GatewayFactory = Callable[[can.BusABC, can.BusABC, Callable[[], float]], PollableGateway]

DEFAULT_CONFIG = resources.DEFAULT_CONFIG        # the embedded config (gateway/resources.py)
_run_ids = itertools.count()


class ForwardingBridge:
    """Plain frame forwarding: the no-gateway reference tests and benchmarks ask for by name.

    `to_planner=False` relays only the planner's frames to the vehicle bus and reads (and drops)
    what arrives there: the bus work of the lockstep gateway, which forwards nothing
    (`lockstep_gateway`), without the gateway.
    """

    def __init__(self, planner_bus: can.BusABC, vehicle_bus: can.BusABC, to_planner: bool = True) -> None:
        self.planner_bus = planner_bus
        self.vehicle_bus = vehicle_bus
        self.to_planner = to_planner

    def poll(self, timeout: float = 0.0, only: str | None = None) -> int:
        n = 0
        pairs: tuple[tuple[can.BusABC, can.BusABC | None], ...] = (
            (self.vehicle_bus, self.planner_bus if self.to_planner else None), (self.planner_bus, self.vehicle_bus))
        if only is not None:
            pairs = (pairs[0],) if only == "vehicle" else (pairs[1],)
        for src, dst in pairs:
            msg = src.recv(0.0)
            while msg is not None:
                if dst is not None:
                    dst.send(msg)
                n += 1
                msg = src.recv(0.0)
        return n


def bridge_factory(planner_bus: can.BusABC, vehicle_bus: can.BusABC, clock) -> ForwardingBridge:
    del clock
    return ForwardingBridge(planner_bus, vehicle_bus)


def relay_factory(planner_bus: can.BusABC, vehicle_bus: can.BusABC, clock) -> ForwardingBridge:
    """The planner's frames relayed to the vehicle bus, the reports read and dropped (a floor)."""
    del clock
    return ForwardingBridge(planner_bus, vehicle_bus, to_planner=False)


def lockstep_config(config: GatewayConfig) -> GatewayConfig:
    """`config` as lockstep runs use it: user-space forwarding off.

    Why: nothing on the simulated buses reads a forwarded frame (the planner takes its pose from the
    INS and the ECU only its command frame), yet forwarding every report to the planner side and
    draining it there is work in every step of every campaign run (docs/performance.md, Session 11).
    With forwarding off the loop is the one a car whose kernel forwards (`dbw-gateway cangw`) runs,
    and every trajectory and cycle record is the same to the bit (tests/test_sim_runner.py). The
    forwarding path itself is exercised by the loop, daemon and real-time tests.
    """
    from ..config import BridgeConfig

    return replace(config, bridge=BridgeConfig(forward=False)) if config.bridge.forward else config


def lockstep_gateway(config: GatewayConfig, planner_bus: can.BusABC, vehicle_bus: can.BusABC,
                     clock: Callable[[], float], telemetry: Telemetry | None = None) -> GatewayLoop:
    """The real gateway loop of `config` as lockstep runs build it (`lockstep_config`)."""
    from ..loop import build_gateway

    return build_gateway(lockstep_config(config), planner_bus=planner_bus, vehicle_bus=vehicle_bus, clock=clock,
                         telemetry=telemetry)


def passthrough_gateway_factory(config_path: str | Path = DEFAULT_CONFIG) -> GatewayFactory:
    """The real `GatewayLoop` from `config_path` with no model: every command passes through unchanged."""
    from ..config import load_config

    config = load_config(config_path, validate_model=False)

    def factory(planner_bus: can.BusABC, vehicle_bus: can.BusABC, clock) -> PollableGateway:
        return lockstep_gateway(config, planner_bus, vehicle_bus, clock)

    return factory


def default_gateway_factory(config_path: str | Path = DEFAULT_CONFIG) -> GatewayFactory:
    """The real gateway loop in pass-through. No fall-back: a gateway that cannot be built is an error,
    never a run that quietly goes without the gateway."""
    return passthrough_gateway_factory(config_path)


def settings_from_config(config_path: str | Path, **overrides: Any) -> SimSettings:
    """SimSettings with the DBC and command roles of a gateway config (one file = one car set-up)."""
    from ..config import load_config

    config = load_config(config_path, validate_model=False)
    roles = config.roles
    return SimSettings(dbc_path=config.dbc_path,
                       command_in=(roles["command_in"].message, roles["command_in"].signal),
                       command_out=(roles["command_out"].message, roles["command_out"].signal),
                       shared_bus=config.shared_bus, config_path=Path(config_path), **overrides)


@dataclass
class SimResult:
    """Time series of one run at every plant step, SI units (steering-wheel angles unless `road_`)."""

    scenario: Scenario
    settings: SimSettings
    completed: bool                      # reached the scenario's end before the time limit
    wall_time_s: float
    frames: dict[str, int]
    t: np.ndarray = field(repr=False)
    x: np.ndarray = field(repr=False)
    y: np.ndarray = field(repr=False)
    yaw: np.ndarray = field(repr=False)
    speed: np.ndarray = field(repr=False)
    s: np.ndarray = field(repr=False)
    lateral_error: np.ndarray = field(repr=False)     # CG, signed, + = left of the path
    heading_error: np.ndarray = field(repr=False)     # yaw − path heading, rad
    u2: np.ndarray = field(repr=False)                # planner command (held between frames)
    u: np.ndarray = field(repr=False)                 # command the ECU received (held)
    sw_angle_true: np.ndarray = field(repr=False)
    sw_angle_measured: np.ndarray = field(repr=False)  # before DBC quantisation
    road_angle: np.ndarray = field(repr=False)
    yaw_rate: np.ndarray = field(repr=False)
    lat_accel: np.ndarray = field(repr=False)
    torque: np.ndarray = field(repr=False)
    ecu_enabled: np.ndarray = field(repr=False)
    ecu_timeout: np.ndarray = field(repr=False)
    ecu_override: np.ndarray = field(repr=False)
    grade: np.ndarray = field(repr=False)
    applied_target: np.ndarray = field(repr=False)    # the delayed target the ECU motor chased

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def left_road(self) -> bool:
        """The run was ended because the car left the road (`SimSettings.stop_off_road_m`)."""
        stop = self.settings.stop_off_road_m
        return stop is not None and len(self.lateral_error) > 0 and abs(float(self.lateral_error[-1])) > stop

    @property
    def realtime_factor(self) -> float:
        return self.duration_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")

    @property
    def max_abs_lateral_error(self) -> float:
        return float(np.max(np.abs(self.lateral_error)))

    def lane_violations(self) -> list[tuple[float, str]]:
        """(time, section) of every step where a body corner is outside a gated lane section."""
        v = self.settings.params.vehicle
        corners = body_corners(self.x, self.y, self.yaw, v.lf + v.front_overhang_m,
                               v.lr + v.rear_overhang_m, 0.5 * v.width_m)
        hits: list[tuple[float, str]] = []
        for lane in self.scenario.lanes:
            cx, cy = corners[:, :, 0], corners[:, :, 1]
            inside_x = (cx >= lane.x_start) & (cx <= lane.x_end)
            outside_y = (cy < lane.y_right) | (cy > lane.y_left)
            bad = np.any(inside_x & outside_y, axis=1)
            hits.extend((float(t), lane.name) for t in self.t[bad])
        return sorted(hits)


def deliver_to_ecu(plant, recv, log) -> tuple[int, int]:
    """Hand every frame waiting on the vehicle bus to the plant's ECU, logging those it took.

    Returns (frames the ECU took, other frames): on a shared bus the others are the planner's own.
    """
    taken = other = 0
    msg = recv(0.0)
    while msg is not None:
        if plant.on_vehicle_frame(msg):
            taken += 1
            if log:
                msg.timestamp = plant.now
                msg.channel = VEHICLE_CHANNEL
                msg.is_rx = True
                log(msg)
        else:
            other += 1
        msg = recv(0.0)
    return taken, other


def send_all(msgs: list[can.Message], send, log, channel: int) -> None:
    """Send each frame on its bus and, when logging, log it on the bus's log channel."""
    for msg in msgs:
        send(msg)
        if log:
            msg.channel = channel
            log(msg)


def _channel_names() -> tuple[str, str]:
    tag = f"sim-{os.getpid()}-{next(_run_ids)}-{uuid.uuid4().hex[:8]}"
    return f"{tag}-planner", f"{tag}-vehicle"


def run_lockstep(scenario: Scenario, settings: SimSettings | None = None,
                 gateway_factory: GatewayFactory | None = None, log_path: str | Path | None = None,
                 trajectory_path: str | Path | None = None, log_start_s: float = 0.0) -> SimResult:
    """Run `scenario` to its end in lockstep and return the time series.

    `gateway_factory=None` puts the real gateway loop in pass-through between planner and ECU (from
    config/gateway.yaml without a model). `log_path` writes the CAN traffic (python-can writer by
    suffix, stamped `log_start_s` + simulated time: 0 keeps the simulated time, the CLI passes
    the wall clock; see `dbw_gateway.sim.logs` for channels); `trajectory_path` the ground-truth CSV.
    """
    settings = settings or SimSettings()
    plant = Plant(scenario, settings)
    factory = gateway_factory or default_gateway_factory(settings.config_path or DEFAULT_CONFIG)
    logger = open_can_log(log_path, log_start_s) if log_path is not None else None
    planner_channel, vehicle_channel = _channel_names()
    if settings.shared_bus:  # one bus: the planner's and the gateway's command frames differ by ID
        vehicle_channel = planner_channel
    # receive_own_messages off: a bus never reads back what it sent
    sim_planner = LockstepBus(channel=planner_channel)
    sim_vehicle = LockstepBus(channel=vehicle_channel)
    gw_planner = LockstepBus(channel=planner_channel)
    gw_vehicle = gw_planner if settings.shared_bus else LockstepBus(channel=vehicle_channel)
    gateway = None
    frames = {"planner_sent": 0, "reports_sent": 0, "ecu_received": 0, "planner_received": 0}
    started = time.perf_counter()
    try:
        gateway = factory(gw_planner, gw_vehicle, lambda: plant.now)
        started = time.perf_counter()  # the real-time factor counts the loop, not building the gateway
        poll = gateway.poll
        planner_send, vehicle_send = sim_planner.send, sim_vehicle.send
        planner_recv, vehicle_recv = sim_planner.recv, sim_vehicle.recv
        log = logger.on_message_received if logger is not None else None
        while not plant.finished:
            sent = plant.planner_frames()
            send_all(sent, planner_send, log, PLANNER_CHANNEL)
            frames["planner_sent"] += len(sent)
            if sent:
                poll(0.0, "planner")      # every report was drained after the last step's sends
            frames["ecu_received"] += deliver_to_ecu(plant, vehicle_recv, log)[0]
            plant.advance()
            reports = plant.report_frames()
            send_all(reports, vehicle_send, log, VEHICLE_CHANNEL)
            frames["reports_sent"] += len(reports)
            if reports:
                poll(0.0, "vehicle")      # the planner side sent nothing since its own poll
            msg = planner_recv(0.0)
            while msg is not None:  # the planner uses its pose from the INS; the reports are drained
                frames["planner_received"] += 1
                msg = planner_recv(0.0)
    finally:
        wall = time.perf_counter() - started
        close = getattr(gateway, "close", None)
        if close is not None:
            close()
        for bus in {id(b): b for b in (sim_planner, sim_vehicle, gw_planner, gw_vehicle)}.values():
            bus.shutdown()
        if logger is not None:
            logger.stop()
    data = plant.recorder.arrays()
    result = SimResult(scenario=scenario, settings=settings, completed=plant.completed, wall_time_s=wall,
                       frames=frames, **data)
    if trajectory_path is not None:
        write_trajectory_csv(result, trajectory_path)
    return result
