"""`GatewayLoop`: the gateway's bus I/O. It wires codec, core and telemetry; it computes nothing.

Two ways to drive it, same frame handling:

* `poll(timeout)` drains both buses once in the caller's thread. The lockstep simulator calls it
  after every send with `clock` = simulated time, so a run is deterministic: the vehicle bus
  (reports) is drained before the planner bus (commands), so a command always sees the reports
  sent before it.
* `start()` / `stop()` run one receive thread per bus (the daemon). Our own threads rather than
  `can.Notifier`: each thread knows its bus's direction, and the daemon's watchdog pings only while
  both are alive (`alive()`), so a dead receive path gets the service restarted.

Frame rules (split bus): a `command_in` frame on the planner bus is decoded, compensated by the core
and sent as `command_out` on the vehicle bus with every other signal copied (enable bits, COUNT);
every other frame is forwarded unchanged both ways when `bridge.forward` is on, except the command
IDs themselves (the planner's command is replaced, never duplicated, and a `command_out` seen on the
vehicle bus is never sent back to the planner). Report frames feed the core from either bus. On one
shared bus nothing is forwarded; command_in and command_out have distinct IDs, so our own output is
never taken for a command. A bad frame is counted, never fatal; a command that cannot be decoded
sends nothing (the ECU's own watchdog then disengages), so the gateway never originates or holds a
command. Telemetry records are handed to the publisher after the core lock is released.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any, Protocol

import can

from .buslink import first_line, open_with_retry
from .checker import CheckerLimits, OutputChecker
from .codec import FrameError, RoleCodec
from .config import GatewayConfig
from .core import CycleResult, GatewayCore
from .errors import BusUnavailable, UserError
from .housekeeping import Housekeeping, restore, state_store
from .wiring import Wiring, build_wiring, open_buses

__all__ = ["GatewayLoop", "Telemetry", "Wiring", "build_gateway", "build_wiring", "open_buses"]

log = logging.getLogger(__name__)

RX_TIMEOUT_S = 0.1          # receive-thread wake-up, bounds how long stop() waits
MAX_CONSECUTIVE_RX_ERRORS = 50   # a bus that fails this often in a row (1 s) is gone: re-open it
RX_ERROR_BACKOFF_S = 0.02
# A receive thread that has not come round its loop for this long is stuck (in a driver call, a
# send into a full socket, a frame): the daemon stops feeding the watchdog. Above the longest wait a
# healthy thread makes (RX_TIMEOUT_S, a bus re-open's back-off of at most 2 s), below what lets
# systemd (WatchdogSec=2) restart a stuck gateway within about 5 s.
RX_STALL_S = 2.5
# Rolling counter of the planner's command (Dataspeed COUNT), audited by the output checker.
COUNTER_SIGNAL = "COUNT"
# A first command whose receive timestamp is further than this from time.time() means the interface
# does not stamp with wall-clock time, so queue age cannot be judged from it.
MAX_TIMESTAMP_SKEW_S = 1.0


class Telemetry(Protocol):
    def publish_cycle(self, record: dict) -> None: ...
    def close(self) -> None: ...


class _NoTelemetry:
    """Used until the daemon attaches a publisher (and in lockstep runs)."""

    def publish_cycle(self, record: dict) -> None:
        pass

    def close(self) -> None:
        pass


@dataclass
class SideCounters:
    """Counters of one receive path. Each is written by one thread only, so no lock is needed."""

    frames_in: int = 0
    frames_out: int = 0          # compensated or passed-through commands sent on the vehicle bus
    frames_forwarded: int = 0
    frames_bad: int = 0
    commands_dropped: int = 0    # planner commands for which nothing was sent
    send_errors: int = 0
    rx_errors: int = 0
    error_frames: int = 0
    # frames not sent because the vehicle bus went silent (frozen) or is being re-opened
    not_sent_bus_silent: int = 0
    # compensated cycles (counted so by the core) whose compensated frame did not reach the bus
    compensated_not_sent: int = 0
    # commands sent as the planner's own because the output checker refused the compensated frame
    checker_passthrough: int = 0
    reconnects: int = 0
    bad_reasons: dict[str, int] = field(default_factory=dict)

    def bad(self, reason: str) -> None:
        self.frames_bad += 1
        self.bad_reasons[reason] = self.bad_reasons.get(reason, 0) + 1


_STATE_FIELDS = ("heartbeat", "last_frame_t", "state")


@dataclass
class SideState:
    """Liveness of one receive path (written by its thread; read by the daemon and the other thread)."""

    heartbeat: float = 0.0                 # monotonic time the thread last came round its loop
    last_frame_t: float = float("-inf")    # monotonic time of the last frame received
    state: str = "up"                      # "up" | "waiting (attempt n): error"


def make_checker(config: GatewayConfig) -> OutputChecker:
    """The output checker for a config: its own copy of the limits and the DBC's two command frames."""
    in_role, out_role = config.roles["command_in"], config.roles["command_out"]
    lim = config.limits
    try:
        return OutputChecker(config.database.get_message_by_name(in_role.message),
                             config.database.get_message_by_name(out_role.message), in_role.signal,
                             out_role.signal,
                             CheckerLimits(lim.max_correction_rad, lim.max_correction_rate_rad_s,
                                           lim.max_command_rad, lim.staleness_s),
                             counter_signal=COUNTER_SIGNAL)
    except ValueError as exc:
        raise UserError(f"{config.path}: roles.command_out: {exc}") from None


class GatewayLoop:
    """Bus I/O around a `GatewayCore`. See the module docstring for the frame rules."""

    def __init__(self, config: GatewayConfig, core: GatewayCore | None, planner_bus: can.BusABC,
                 vehicle_bus: can.BusABC, telemetry: Telemetry | None = None,
                 clock: Callable[[], float] = time.monotonic, *, wiring: Wiring | None = None,
                 owns_buses: bool = False):
        if wiring is None:
            wiring = build_wiring(config)
            if core is not None:
                wiring = Wiring(**{**{f.name: getattr(wiring, f.name) for f in fields(Wiring)}, "core": core})
        self._wiring = wiring
        self.checker = make_checker(wiring.config)
        self._command_seq = 0     # planner command frames handled (the checker's frame numbers)
        # core counters of the wirings a reload replaced: status adds them, so counts never go back
        self._retired: dict[str, int] = {}
        self.planner_bus = planner_bus
        self.vehicle_bus = vehicle_bus
        self.shared = planner_bus is vehicle_bus
        self.telemetry: Telemetry = telemetry if telemetry is not None else _NoTelemetry()
        self.clock = clock
        self.owns_buses = owns_buses
        self._lock = threading.Lock()
        self._planner_side = SideCounters()
        self._vehicle_side = SideCounters()
        self._planner_state = SideState()
        self._vehicle_state = SideState()
        # a bus that stayed away past buses.wait_s (the daemon exits 3 with it)
        self.failure: BusUnavailable | None = None
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self._started_at = time.monotonic()
        # Whether the planner bus stamps frames with wall-clock time (python-can virtual/remote,
        # SocketCAN do; some USB adapters count from power-up). Written by the planner thread only.
        self._wallclock_stamps: bool | None = None
        self.latency_last_s = float("nan")
        self.latency_max_s = 0.0
        # Online estimates and the state file (gateway/housekeeping.py): restored now, refreshed by
        # the housekeeping thread while the receive threads run.
        store = state_store(wiring)
        restore(wiring.core, store)
        self.housekeeping = Housekeeping(self._lock, lambda: self._wiring.core, store)

    # ------------------------------------------------------------------------------ public state

    @property
    def config(self) -> GatewayConfig:
        return self._wiring.config

    @property
    def core(self) -> GatewayCore:
        return self._wiring.core

    @property
    def codec(self) -> RoleCodec:
        return self._wiring.codec

    @property
    def counters(self) -> dict[str, Any]:
        """Sum of both receive paths plus the core's cycle and pass-through counts."""
        out: dict[str, Any] = {}
        bad_reasons: dict[str, int] = {}
        for side in (self._planner_side, self._vehicle_side):
            for f in fields(SideCounters):
                if f.name == "bad_reasons":
                    for reason, n in side.bad_reasons.copy().items():  # copy(): atomic vs the rx thread
                        bad_reasons[reason] = bad_reasons.get(reason, 0) + n
                else:
                    out[f.name] = out.get(f.name, 0) + getattr(side, f.name)
        out["bad_reasons"] = bad_reasons
        core = dict(self.core.counters)
        for name, n in self._retired.items():
            core[name] = core.get(name, 0) + n
        out["core"] = core
        return out

    def bus_states(self, now: float | None = None) -> dict[str, str]:
        """"up", "silent" (talked, then nothing for longer than the staleness limit) or "waiting ..."."""
        now = time.monotonic() if now is None else now
        staleness = self.config.limits.staleness_s
        out = {}
        sides = (("planner", self._planner_state),) if self.shared else \
            (("planner", self._planner_state), ("vehicle", self._vehicle_state))
        for name, st in sides:
            if st.state != "up":
                out[name] = st.state
            elif self._threads and now - st.last_frame_t > staleness and st.last_frame_t > float("-inf"):
                out[name] = f"silent {now - st.last_frame_t:.1f} s"
            else:
                out[name] = "up"
        return out

    def progress_problem(self, now: float | None = None) -> str | None:
        """None while every receive path makes progress, else what is stuck (the watchdog's test)."""
        if self.failure is not None:
            return str(self.failure)
        if not self.alive():
            return "a receive thread has ended"
        now = time.monotonic() if now is None else now
        sides = (("planner", self._planner_state),) if self.shared else \
            (("planner", self._planner_state), ("vehicle", self._vehicle_state))
        for name, st in sides:
            if now - st.heartbeat > RX_STALL_S:
                return f"the {name} receive path has not come round for {now - st.heartbeat:.1f} s"
        return None

    def status(self) -> dict[str, Any]:
        """The 1 Hz status: counters, pass-through reasons, model, uptime (for telemetry and logs)."""
        counters = self.counters
        core_counters = counters.pop("core")
        passthrough = {k: v for k, v in core_counters.items() if k not in ("cycles", "compensated")}
        # The core counts a cycle `compensated` when it computes the correction; only those whose
        # compensated frame reached the bus are; the checker's refusals are pass-through `checker`.
        passthrough["checker"] = counters["checker_passthrough"]
        cfg = self.config
        return {
            "uptime_s": time.monotonic() - self._started_at,
            **{k: counters[k] for k in ("frames_in", "frames_out", "frames_forwarded", "frames_bad",
                                        "commands_dropped", "send_errors", "rx_errors", "error_frames",
                                        "not_sent_bus_silent", "reconnects")},
            "bad_reasons": counters["bad_reasons"],
            "cycles": core_counters.get("cycles", 0),
            "compensated": core_counters.get("compensated", 0) - counters["compensated_not_sent"],
            "passthrough": passthrough,
            "checker": self.checker.status(),
            "buses": self.bus_states(),
            "model_id": self.core.model_id,
            "adaptation": self.core.supervisor_status(),
            "latency_last_s": self.latency_last_s,
            "latency_max_s": self.latency_max_s,
            "online": self.core.online.status(),
            "config": {"path": str(cfg.path), "planner_bus": cfg.planner_bus.describe(),
                       "vehicle_bus": cfg.vehicle_bus.describe(), "shared_bus": cfg.shared_bus,
                       "forward": self._wiring.forward, "compensator_enabled": cfg.compensator.mode == "on",
                       "compensator_mode": self.core.mode},
        }

    # ---------------------------------------------------------------------------------- lockstep

    def poll(self, timeout: float = 0.0, only: str | None = None) -> int:
        """Drain both buses once in the caller's thread; returns the number of frames handled.

        The vehicle bus first (reports), then the planner bus (commands), then the vehicle bus again
        so frames that arrived meanwhile are not left for the next call. `timeout` bounds the wait
        for the first frame on the planner bus only. `only` ("planner" or "vehicle", split bus):
        drain just that bus, for a lockstep caller that has just sent there and knows nothing can
        have arrived on the other (the simulator: it saves the empty reads).
        """
        if self.shared or only == "planner":  # one bus: every frame is read once, in arrival order
            handled = self._drain(self.planner_bus, True, timeout)
        elif only == "vehicle":
            handled = self._drain(self.vehicle_bus, False, 0.0)
        elif only is None:
            handled = self._drain(self.vehicle_bus, False, 0.0)
            handled += self._drain(self.planner_bus, True, timeout)
            handled += self._drain(self.vehicle_bus, False, 0.0)
        else:
            raise ValueError(f"only must be 'planner', 'vehicle' or None, got {only!r}")
        self.housekeeping.poll()     # online estimates refresh in line on grid time (no threads here)
        return handled

    def _drain(self, bus: can.BusABC, from_planner: bool, timeout: float) -> int:
        n = 0
        wait = timeout
        while True:
            try:
                msg = bus.recv(wait)
            except Exception as exc:  # a failed bus is counted like in the threads, never fatal
                side = self._planner_side if from_planner else self._vehicle_side
                side.rx_errors += 1
                if side.rx_errors == 1:
                    log.warning("receive on the %s bus failed: %s", "planner" if from_planner else "vehicle", exc)
                return n
            if msg is None:
                return n
            wait = 0.0
            n += 1
            self.handle(msg, from_planner)

    # ------------------------------------------------------------------------------------ threads

    def start(self) -> None:
        """One receive thread per bus (one in total for a shared bus)."""
        if self._threads:
            raise RuntimeError("GatewayLoop already started")
        self._stop.clear()
        sides = [(True, "planner")]
        if not self.shared:
            sides.append((False, "vehicle"))
        now = time.monotonic()
        self._planner_state.heartbeat = self._vehicle_state.heartbeat = now
        for from_planner, name in sides:
            thread = threading.Thread(target=self._rx_loop, args=(from_planner,), name=f"rx-{name}",
                                      daemon=True)
            self._threads.append(thread)
            thread.start()
        self.housekeeping.start()

    def alive(self) -> bool:
        """True while every receive thread runs (the daemon pings the watchdog only then)."""
        return bool(self._threads) and not self._stop.is_set() and all(t.is_alive() for t in self._threads)

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the receive threads, waiting at most `timeout` in total (a stuck one is left behind)."""
        self._stop.set()
        deadline = time.monotonic() + timeout
        for thread in self._threads:
            thread.join(max(0.0, deadline - time.monotonic()))
        self._threads = []
        self.housekeeping.stop(max(0.0, deadline - time.monotonic()))

    def close(self, timeout: float = 2.0) -> bool:
        """Stop, then shut the buses down if this loop opened them, all within `timeout`.

        A bus whose shutdown does not return (python-can-remote waits forever for a frozen server
        to close the socket) is abandoned in its daemon thread; False says so (the daemon then exits
        without the interpreter's teardown, which would try to close it again).
        """
        deadline = time.monotonic() + timeout
        self.stop(timeout / 2)
        self.housekeeping.flush()       # the state file (off the control path, before the buses)
        closed = True
        if self.owns_buses:
            buses = (self.planner_bus,) if self.shared else (self.planner_bus, self.vehicle_bus)
            closers = [_shutdown_in_background(bus) for bus in buses]
            for closer in closers:
                closer.join(max(0.0, deadline - time.monotonic()))
                if closer.is_alive():
                    closed = False
                    log.warning("%s did not close within %.1f s; abandoned", closer.name, timeout)
        return closed

    def _bus(self, from_planner: bool) -> can.BusABC:
        return self.planner_bus if from_planner or self.shared else self.vehicle_bus

    def _rx_loop(self, from_planner: bool) -> None:
        side = self._planner_side if from_planner else self._vehicle_side
        state = self._planner_state if from_planner else self._vehicle_state
        consecutive_errors = 0
        bus = self._bus(from_planner)
        while not self._stop.is_set():
            state.heartbeat = time.monotonic()
            try:
                msg = bus.recv(RX_TIMEOUT_S)
            except Exception as exc:  # the bus itself failed (driver error, remote server gone)
                side.rx_errors += 1
                consecutive_errors += 1
                if consecutive_errors >= MAX_CONSECUTIVE_RX_ERRORS:
                    log.error("%s bus failed %d times in a row: %s", "planner" if from_planner else "vehicle",
                              consecutive_errors, first_line(exc))
                    if not self.owns_buses or not self._reopen(from_planner):
                        return
                    bus = self._bus(from_planner)
                    consecutive_errors = 0
                    continue
                time.sleep(RX_ERROR_BACKOFF_S)
                continue
            consecutive_errors = 0
            if msg is None:
                continue
            state.last_frame_t = time.monotonic()
            try:
                self.handle(msg, from_planner, check_age=True)
            except Exception:  # a bug must not kill the receive path; it is logged and counted
                side.bad("internal")
                log.exception("error handling frame 0x%X", msg.arbitration_id)

    def _reopen(self, from_planner: bool) -> bool:
        """Re-open a lost bus (the thread's own), waiting up to `buses.wait_s`. False: stopping or gone.

        Meanwhile nothing is sent to it (state != "up"); when it is gone for good, `failure` is set
        and the daemon exits 3.
        """
        name = "planner" if from_planner or self.shared else "vehicle"
        state = self._planner_state if from_planner else self._vehicle_state
        side = self._planner_side if from_planner else self._vehicle_side
        cfg = self.config
        bus_config = cfg.planner_bus if name == "planner" else cfg.vehicle_bus
        state.state = "lost"
        _shutdown_in_background(self._bus(from_planner))

        def attempt_failed(n: int, error: str) -> None:
            state.state = f"waiting (attempt {n}): {error}"
            state.heartbeat = time.monotonic()
            if n == 1 or n % 10 == 0:
                log.warning("buses.%s: %s", name, state.state)

        try:
            bus = open_with_retry(lambda: can.Bus(**bus_config.kwargs()), f"{cfg.path}: buses.{name}",
                                  wait_s=cfg.bus_wait_s, stop=self._stop, on_attempt=attempt_failed)
        except BusUnavailable as exc:
            self.failure = exc
            return False
        if bus is None:
            return False
        if self.shared:
            self.planner_bus = self.vehicle_bus = bus
        elif name == "planner":
            self.planner_bus = bus
        else:
            self.vehicle_bus = bus
        state.last_frame_t = float("-inf")
        state.state = "up"
        side.reconnects += 1
        log.warning("buses.%s: open again", name)
        return True

    def _vehicle_unsendable(self) -> bool:
        """The vehicle bus must not be sent to: being re-opened, or it talked and then went silent
        for longer than the staleness limit (frozen: what is sent now would arrive late)."""
        st = self._vehicle_state
        if st.state != "up":
            return True
        if self.shared or not self._threads:
            return False
        return time.monotonic() - st.last_frame_t > self.config.limits.staleness_s and \
            st.last_frame_t > float("-inf")

    # ------------------------------------------------------------------------------- frame rules

    def handle(self, msg: can.Message, from_planner: bool, check_age: bool = False) -> None:
        """Apply the frame rules to one received frame (called by poll() and by the threads).

        `check_age` (the threads): a planner command that waited longer than `limits.staleness_s`
        in the receive queue (the process stalled, a reload took long) is dropped, not sent late:
        the ECU must see silence, not a burst of old commands. Lockstep poll() runs on simulated
        time and its frames are fresh by construction, so it does not check.
        """
        received = time.perf_counter()
        now = self.clock()
        side = self._planner_side if from_planner else self._vehicle_side
        side.frames_in += 1
        w = self._wiring
        if msg.is_error_frame:
            side.error_frames += 1
            return
        key = (msg.arbitration_id, bool(msg.is_extended_id))
        if key == w.command_in_key and from_planner and not msg.is_remote_frame:
            origin = now     # when the frame was on the planner bus (the checker's freshness base)
            if check_age and self._wallclock_stamps is not False:
                age = time.time() - msg.timestamp
                if self._wallclock_stamps is None:   # decided once, on the first command
                    self._wallclock_stamps = abs(age) < MAX_TIMESTAMP_SKEW_S
                    if not self._wallclock_stamps:
                        log.warning("planner bus timestamps are not wall-clock (offset %.3g s): "
                                    "stale-command check off", age)
                if self._wallclock_stamps and age > w.config.limits.staleness_s:
                    side.bad("stale_command")
                    side.commands_dropped += 1
                    return
                if self._wallclock_stamps and age > 0.0:
                    origin = now - age
            self._command(w, msg, now, received, side, origin)
            return
        if from_planner and msg.arbitration_id in (w.command_in_key[0], w.command_out_key[0]):
            # The command's ID in another format (extended, remote) is no command the gateway
            # checks: never forwarded, so nothing that looks like a steering command bypasses the
            # gate and the checker (an ECU that ignores the IDE bit would take it for one).
            side.bad("command_id_lookalike")
            return
        if w.forward:
            if from_planner and key != w.command_out_key:
                if self._vehicle_unsendable():
                    side.not_sent_bus_silent += 1
                else:
                    self._send(self.vehicle_bus, msg, side, forwarded=True)
            elif not from_planner and key != w.command_in_key and key != w.command_out_key:
                self._send(self.planner_bus, msg, side, forwarded=True)
        if msg.arbitration_id in w.codec.report_ids and not msg.is_extended_id and not msg.is_remote_frame:
            try:
                values = w.codec.decode_report(msg.arbitration_id, msg.data)
            except FrameError as exc:
                side.bad(exc.reason)
                return
            with self._lock:
                w.core.on_report(values, now)

    def _command(self, w: Wiring, msg: can.Message, now: float, received: float, side: SideCounters,
                 origin: float | None = None) -> None:
        """One planner command; `origin` (clock time the frame was on the bus, default `now`) is what
        the output checker judges freshness from, so nothing older than the staleness limit, counted
        from the planner bus's own stamp, is sent.

        The core's output is computed, checked and sent first; its bookkeeping (`finish_command`:
        online estimates, supervisor, telemetry record) runs after the send, whatever happened to
        the frame, so the ECU's frame does not wait for work only the next cycles need.
        """
        origin = now if origin is None else origin
        self.checker.audit_counter(msg.data)
        try:
            command = w.codec.decode_command(msg.data)
        except FrameError as exc:
            side.bad(exc.reason)
            side.commands_dropped += 1
            return
        reports = command.roles or None     # roles the planner's frame carries (e.g. desired_yaw_rate)
        with self._lock:
            result = w.core.command_output(command.u2, command.enabled, now, reports)
        latency: float | None = None
        refused: str | None = None
        try:
            latency, refused = self._emit(w, msg, command, result, now, side, origin, received)
        finally:
            with self._lock:
                record = w.core.finish_command()
            if refused is not None:   # the checker refused the compensated frame: the planner's went
                record.update(u=command.u2, u1=0.0, mode="passthrough", reason="checker", checker=refused)
            self._publish(record, received, latency)

    def _emit(self, w: Wiring, msg: can.Message, command: Any, result: CycleResult, now: float,
              side: SideCounters, origin: float, received: float) -> tuple[float | None, str | None]:
        """Encode, check and send the command's frame. Returns (frame latency in s when it was sent,
        the checker's verdict when it refused the compensated frame and the planner's went instead)."""
        if not result.send:
            side.commands_dropped += 1
            return None, None
        compensated = result.reason == ""   # as the core counted it; corrected below if not sent so
        data: bytes | None = None
        if compensated:
            try:
                data = w.codec.encode_command(result.u, command)
            except FrameError as exc:   # the compensated value does not fit the frame
                side.bad(f"encode_{exc.reason}")
                side.compensated_not_sent += 1
                compensated = False
        if data is None:                # pass-through: the planner's own value
            data = self._passthrough_data(w, command, side)
            if data is None:
                return None, None
        # The independent last line: every frame is checked against the planner frame it answers.
        self._command_seq += 1
        seq = self._command_seq
        if self._vehicle_unsendable():   # frozen or re-opening: what is sent now would arrive late
            side.not_sent_bus_silent += 1
            side.commands_dropped += 1
            if compensated:
                side.compensated_not_sent += 1
            return None, None
        checker = self.checker
        refused: str | None = None
        verdict = checker.check(msg.data, data, origin, self.clock(), planner_seq=seq,
                                command_time=now, passthrough=not compensated)
        if verdict is not None and compensated and verdict not in ("stale", "duplicate"):
            # a compensated frame the checker refuses: the planner's own command goes instead
            side.checker_passthrough += 1
            side.compensated_not_sent += 1
            compensated = False
            refused = verdict
            data = self._passthrough_data(w, command, side)
            if data is None:
                return None, refused
            verdict = checker.check(msg.data, data, origin, self.clock(), planner_seq=seq,
                                    command_time=now, passthrough=True)
        if verdict is not None:         # stale or repeated answer, or a broken pass-through: nothing
            side.bad(f"checker_{verdict}")
            side.commands_dropped += 1
            if compensated:
                side.compensated_not_sent += 1
            return None, refused
        out = can.Message(arbitration_id=w.command_out_key[0], is_extended_id=w.command_out_extended,
                          data=data, is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch)
        if not self._send(self.vehicle_bus, out, side, forwarded=False):
            side.commands_dropped += 1
            if compensated:
                side.compensated_not_sent += 1
            return None, refused
        latency = time.perf_counter() - received
        self.latency_last_s = latency
        if latency > self.latency_max_s:
            self.latency_max_s = latency
        return latency, refused

    def _passthrough_data(self, w: Wiring, command: Any, side: SideCounters) -> bytes | None:
        """The planner's own command re-encoded for command_out, or None (counted) if it cannot be."""
        try:
            return w.codec.encode_command(command.u2, command)
        except FrameError as exc:
            side.bad(f"encode_{exc.reason}")
            side.commands_dropped += 1
            return None

    def _send(self, bus: can.BusABC, msg: can.Message, side: SideCounters, forwarded: bool) -> bool:
        try:
            bus.send(msg, timeout=0.0)
        except Exception as exc:  # CanOperationError, buffer full, remote gone: counted, never fatal
            side.send_errors += 1
            if side.send_errors in (1, 10, 100, 1000) or side.send_errors % 10000 == 0:
                log.warning("send of 0x%X failed (%d send errors so far): %s", msg.arbitration_id,
                            side.send_errors, exc)
            return False
        if forwarded:
            side.frames_forwarded += 1
        else:
            side.frames_out += 1
        return True

    def _publish(self, record: dict, received: float, latency: float | None = None) -> None:
        if latency is not None:
            record["latency_s"] = latency
        try:
            self.telemetry.publish_cycle(record)
        except Exception:  # telemetry must never take the control path down
            log.exception("telemetry publish failed")

    # ------------------------------------------------------------------------------------ reload

    def swap(self, wiring: Wiring) -> None:
        """Switch to a fully built new wiring (SIGHUP). Buses stay; only codec/core/config change.

        The old core's counters are kept (status adds them), so no count goes backwards; the new
        checker takes over the old one's stream state and counters.
        """
        checker = make_checker(wiring.config)
        store = state_store(wiring)                 # file I/O before the lock ...
        with self._lock:
            old = self._wiring.core.counters
            for name, n in old.items():
                self._retired[name] = self._retired.get(name, 0) + n
            checker.inherit(self.checker)
            previous = self.housekeeping.swap(self._wiring.core, wiring.core, store)
            self._wiring = wiring
            self.checker = checker
        if previous is not None:
            previous.save()                         # ... and after it


def _shutdown_in_background(bus: can.BusABC) -> threading.Thread:
    """bus.shutdown() in a daemon thread (it may never return); errors are logged, never raised."""
    def close() -> None:
        try:
            bus.shutdown()
        except Exception as exc:  # a bus whose other end is gone may fail to close cleanly
            log.warning("closing %s: %s", getattr(bus, "channel_info", bus), first_line(exc))
            # python-can's BusABC.__del__ calls shutdown() again at exit and prints its traceback
            # when it fails again: the bus is closed as far as it ever will be
            bus._is_shutdown = True

    thread = threading.Thread(target=close, name=f"close {getattr(bus, 'channel_info', 'bus')}", daemon=True)
    thread.start()
    return thread


def build_gateway(config: GatewayConfig, planner_bus: can.BusABC | None = None,
                  vehicle_bus: can.BusABC | None = None, clock: Callable[[], float] = time.monotonic,
                  telemetry: Telemetry | None = None) -> GatewayLoop:
    """Wire a `GatewayLoop` from a validated config; opens the buses unless both are given."""
    wiring = build_wiring(config)
    owns = False
    if planner_bus is None and vehicle_bus is None:
        planner_bus, vehicle_bus = open_buses(config)
        owns = True
    elif planner_bus is None or vehicle_bus is None:
        if config.shared_bus:
            planner_bus = vehicle_bus = planner_bus or vehicle_bus
        else:
            raise ValueError("give both planner_bus and vehicle_bus, or neither")
    assert planner_bus is not None and vehicle_bus is not None
    return GatewayLoop(config, None, planner_bus, vehicle_bus, telemetry=telemetry, clock=clock,
                       wiring=wiring, owns_buses=owns)
