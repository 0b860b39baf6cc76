"""Real-time runner: the same `Plant` paced by the wall clock on any python-can bus, for hardware in the loop.

The gateway is not in this process: `dbw-gateway run` (or a real one) sits between the planner bus and
the vehicle bus. The planner sends on the planner bus; the ECU and the sensors live on the vehicle bus
(one object when both are the same bus). Frames are logged like the lockstep logs: `log_start_s` (the
CLI: the wall clock at the start) plus the simulated time.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import can

from .logs import PLANNER_CHANNEL, VEHICLE_CHANNEL, open_can_log, write_trajectory_csv
from .plant import Plant, SimSettings
from .runner import SimResult, deliver_to_ecu, send_all
from .scenarios import Scenario


def run_realtime(scenario: Scenario, settings: SimSettings, planner_bus: can.BusABC, vehicle_bus: can.BusABC,
                 log_path: str | Path | None = None, trajectory_path: str | Path | None = None,
                 stop: threading.Event | None = None, clock=time.monotonic, sleep=time.sleep,
                 log_start_s: float = 0.0) -> SimResult:
    """Run `scenario` in wall-clock time until it ends or `stop` is set; the buses stay open."""
    plant = Plant(scenario, settings)
    shared = planner_bus is vehicle_bus
    logger = open_can_log(log_path, log_start_s) if log_path is not None else None
    log = logger.on_message_received if logger is not None else None
    frames = {"planner_sent": 0, "reports_sent": 0, "ecu_received": 0, "planner_received": 0, "overruns": 0}
    stop = stop or threading.Event()
    dt = plant.dt
    started = clock()
    try:
        while not plant.finished and not stop.is_set():
            sent = plant.planner_frames()
            send_all(sent, planner_bus.send, log, PLANNER_CHANNEL)
            frames["planner_sent"] += len(sent)
            # everything that arrived for the ECU since the last step
            taken, other = deliver_to_ecu(plant, vehicle_bus.recv, log)
            frames["ecu_received"] += taken
            if shared:
                frames["planner_received"] += other
            if not shared:
                msg = planner_bus.recv(0.0)
                while msg is not None:
                    frames["planner_received"] += 1
                    msg = planner_bus.recv(0.0)
            plant.advance()
            # pace: the state at plant.now is reported when the wall clock reaches it
            wait = started + plant.now - clock()
            if wait > 0:
                sleep(wait)
            elif wait < -dt:
                frames["overruns"] += 1
            reports = plant.report_frames()
            send_all(reports, vehicle_bus.send, log, VEHICLE_CHANNEL)
            frames["reports_sent"] += len(reports)
    finally:
        wall = clock() - started
        if logger is not None:
            logger.stop()
    result = SimResult(scenario=scenario, settings=settings, completed=plant.completed, wall_time_s=wall,
                       frames=frames, **plant.recorder.arrays())
    if trajectory_path is not None:
        write_trajectory_csv(result, trajectory_path)
    return result
