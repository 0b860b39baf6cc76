"""From a validated config to the objects the loop runs: codec, predictor, compensator, limits, core.

Why its own module: a reload (SIGHUP) builds a complete new `Wiring` off the control path and the
loop swaps it in at once, so building must not touch the buses; `open_buses` is the one place the
buses are opened (daemon, simulator CLI, recorder).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from dataclasses import dataclass

import can

from .adaptation import DEFAULT_TAU_S, GainAdaptation, LoopSupervisor
from .codec import RoleCodec
from .compensator import PiPdCompensator
from .config import BusConfig, GatewayConfig
from .core import GatewayCore
from .errors import BusUnavailable
from .guard import StabilityGuard
from .predictor import OnnxPredictor
from .safety import SafetyLimits


@dataclass(frozen=True)
class Wiring:
    """Everything a reload swaps at once: the config and the objects built from it."""

    config: GatewayConfig
    codec: RoleCodec
    core: GatewayCore
    command_in_key: tuple[int, bool]
    command_out_key: tuple[int, bool]
    command_out_extended: bool
    forward: bool


def build_wiring(config: GatewayConfig) -> Wiring:
    """Build codec, predictor, compensator, limits and core from a validated config (no I/O)."""
    roles = {role: (rs.message, rs.signal) for role, rs in config.roles.items()}
    in_msg = config.database.get_message_by_name(config.roles["command_in"].message)
    out_msg = config.database.get_message_by_name(config.roles["command_out"].message)
    # The planner's enable bit: the Dataspeed layout calls it EN. A DBC without one has none.
    enable_signal = "EN" if "EN" in in_msg.signal_tree else None
    codec = RoleCodec(config.database, roles, enable_signal=enable_signal)
    predictor = None
    if config.model is not None:
        predictor = OnnxPredictor(config.model.path, config.model.metadata, sha256=config.model.sha256,
                                  session=config.model.session)
    comp = config.compensator
    compensator = PiPdCompensator(comp.kp, comp.ki, comp.kd, comp.period_s, comp.yaw_rate_threshold_rad_s)
    lim = config.limits
    limits = SafetyLimits(lim.max_correction_rad, lim.max_correction_rate_rad_s, lim.max_command_rad,
                          lim.max_lateral_accel_m_s2, lim.staleness_s)
    core = GatewayCore(roles=codec.roles, predictor=predictor, compensator=compensator, limits=limits,
                       period_s=comp.period_s, wheelbase_m=config.vehicle.wheelbase_m,
                       steer_ratio=config.vehicle.steer_ratio, mode=comp.mode, online=config.online,
                       gain_schedule_m_s=comp.gain_schedule_m_s,
                       gain_schedule_accel_m_s2=comp.gain_schedule_accel_m_s2,
                       supervisor=build_supervisor(config))
    return Wiring(config=config, codec=codec, core=core,
                  command_in_key=(in_msg.frame_id, bool(in_msg.is_extended_frame)),
                  command_out_key=(out_msg.frame_id, bool(out_msg.is_extended_frame)),
                  command_out_extended=bool(out_msg.is_extended_frame),
                  forward=config.bridge.forward and not config.shared_bus)


def build_supervisor(config: GatewayConfig) -> LoopSupervisor | None:
    """The stability guard and the gain adaptation (contract C), or None when both are off (g = 1)."""
    if not (config.adaptation.enabled or config.guard.enabled):
        return None
    tau_s = config.model.metadata.tau_s if config.model is not None else DEFAULT_TAU_S
    adaptation = GainAdaptation(config.adaptation, wheelbase_m=config.vehicle.wheelbase_m,
                                steer_ratio=config.vehicle.steer_ratio, tau_s=tau_s,
                                period_s=config.compensator.period_s)
    guard = StabilityGuard(config.guard, max_correction_rad=config.limits.max_correction_rad)
    return LoopSupervisor(adaptation, guard)


def open_buses(config: GatewayConfig) -> tuple[can.BusABC, can.BusABC]:
    """(planner_bus, vehicle_bus); the same object twice for one shared bus."""
    planner = _open(config.planner_bus, "buses.planner", config)
    if config.shared_bus:
        return planner, planner
    try:
        vehicle = _open(config.vehicle_bus, "buses.vehicle", config)
    except BusUnavailable:
        planner.shutdown()
        raise
    return planner, vehicle


@contextlib.contextmanager
def buses_until_sigterm(config: GatewayConfig) -> Iterator[tuple[can.BusABC, can.BusABC, threading.Event]]:
    """(planner_bus, vehicle_bus, stop) for a real-time run on the config's buses (sim and replay
    --realtime): SIGTERM sets `stop`, so `kill` ends the run the way its own end does and its outputs
    are still written. On leaving, `stop` is set (a Ctrl-C or an error ends the run too), the previous
    SIGTERM handler is back and each bus is shut down once (a shared bus is one object). Main thread
    only, as signal.signal is."""
    planner_bus, vehicle_bus = open_buses(config)
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        yield planner_bus, vehicle_bus, stop
    finally:
        stop.set()
        signal.signal(signal.SIGTERM, previous)
        for bus in {id(b): b for b in (planner_bus, vehicle_bus)}.values():
            bus.shutdown()


def _open(bus_config: BusConfig, key: str, config: GatewayConfig) -> can.BusABC:
    try:
        return can.Bus(**bus_config.kwargs())
    except Exception as exc:  # python-can raises CanError, OSError, ValueError... per interface
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        # not a configuration error (exit 3, restarted): an adapter may appear late, a server restart
        raise BusUnavailable(f"{config.path}: {key}: cannot open {bus_config.describe()} ({first[:200]})") from None
