"""`dbw-gateway run --config PATH`: the daemon. Validate, open buses, run the loop, publish, obey systemd.

Lifecycle:
* start: the config (with DBC and model) is validated before any bus opens; any problem is one line
  and exit 2. A configured model that is missing or invalid is such a problem: the gateway does not
  silently start uncompensated. `model: null` or `compensator.mode: off` start a deliberate
  pass-through gateway (logged as a warning). A model that misbehaves at run time (non-finite or
  implausible output) makes the core pass the planner's command through, cycle by cycle.
* buses: one that cannot open is waited for (gateway/buslink.py: retries with back-off, STATUS=
  "waiting for buses.planner ..."), up to `buses.wait_s`, then exit 3. A bus lost while running is
  re-opened the same way by its receive path (nothing is sent to it meanwhile).
* telemetry: a Zenoh session that cannot open (its port taken by another process, which could then
  speak as the gateway's telemetry) stops the start with exit 4, unless `telemetry.required: false`
  says steering should run without it.
* READY=1 once both receive threads run; STATUS= every second; WATCHDOG=1 at half of
  WATCHDOG_USEC, only while every receive path makes progress (its thread went round its loop
  within RX_STALL_S: not stuck in a driver call, a send or a frame). This thread, the one that pings,
  does nothing slow: start-up, reload and shutdown run in threads of their own.
* SIGTERM / SIGINT: STOPPING=1, stop the threads, close the buses and telemetry, exit 0, within
  STOP_DEADLINE_S whatever the buses do (a bus whose close never returns is abandoned).
* SIGHUP: RELOADING=1, then in a reload thread: load and validate the new config and build the new
  codec/model/core fully, then swap them in under the core lock (counters carry over). On any error
  the old ones stay and one line is logged. Bus and telemetry settings cannot change on reload (that
  needs new sockets): such a reload is refused the same way; restart the service to apply them.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
from typing import Any

from . import control_build
from .buslink import first_line, open_with_retry
from .config import GatewayConfig, load_config
from .errors import EXIT_INTERNAL, UserError
from .realtime import apply_from_environment
from .sdnotify import SystemdNotifier, watchdog_interval_s

log = logging.getLogger("dbw_gateway.daemon")

STATUS_PERIOD_S = 1.0       # STATUS= to systemd
STATUS_LOG_PERIOD_S = 60.0  # one status line in the journal per minute
# SIGTERM to exit: systemd's TimeoutStopSec is 5 s, the promise 2 s. Threads get this long to
# finish and buses and telemetry to close; what is still running then is abandoned (os._exit).
STOP_DEADLINE_S = 1.5
# The supervisor wakes at least this often: a stop, a reload's end or a failed receive path is seen
# within it, and a start-up that waits for a bus keeps the watchdog fed.
SUPERVISE_TICK_S = 0.1
# A start-up step (one bus-open attempt, the telemetry session) that has run this long without
# returning is hung: the watchdog is then no longer fed, so systemd restarts the gateway.
START_STEP_STALL_S = 10.0


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser("run", help="run the gateway daemon",
                                   description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="path of the gateway YAML config")
    parser.set_defaults(func=run)
    return parser


def status_line(status: dict[str, Any]) -> str:
    passthrough = {k: v for k, v in (status.get("passthrough") or {}).items() if v}
    top = max(passthrough.items(), key=lambda kv: kv[1])[0] if passthrough else "-"
    line = (f"in {status['frames_in']} out {status['frames_out']} fwd {status['frames_forwarded']} "
            f"bad {status['frames_bad']} compensated {status['compensated']}/{status['cycles']} "
            f"passthrough-top {top} model {status['model_id'] or 'none'}")
    if status.get("error_frames"):
        line += f" error-frames {status['error_frames']}"
    buses = status.get("buses")
    if buses and any(state != "up" for state in buses.values()):
        line += " buses " + ", ".join(f"{name} {state}" for name, state in buses.items())
    return line


class Daemon:
    """Owns the loop, the telemetry publisher and the systemd conversation."""

    def __init__(self, config_path: str, notifier: SystemdNotifier | None = None):
        self.config_path = config_path
        self.notifier = notifier or SystemdNotifier()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._reload_requested = False
        self._reloading: threading.Thread | None = None
        self.loop: Any = None
        self.telemetry: Any = None
        self.config: GatewayConfig | None = None
        # start-up, done in a thread so this one keeps answering signals and the watchdog
        self._start_error: BaseException | None = None
        self._start_status = "starting"
        self._start_step_began = time.monotonic()

    # ------------------------------------------------------------------------------- signals

    def _on_stop(self, signum: int, frame: Any) -> None:
        self._stop.set()
        self._wake.set()

    def _on_reload(self, signum: int, frame: Any) -> None:
        self._reload_requested = True
        self._wake.set()

    # ------------------------------------------------------------------------------- running

    def run(self) -> int:
        config = load_config(self.config_path)
        self.config = config
        for warning in config.warnings:
            log.warning("%s", warning)
        signal.signal(signal.SIGTERM, self._on_stop)
        signal.signal(signal.SIGINT, self._on_stop)
        signal.signal(signal.SIGHUP, self._on_reload)
        watchdog = watchdog_interval_s()
        code = EXIT_INTERNAL
        error: UserError | None = None
        try:
            code = self._supervise(config, watchdog)
            return code
        except UserError as exc:    # a bus that stayed away (3), telemetry that cannot open (4)
            code, error = exc.exit_code, exc
            raise
        finally:
            self._shutdown(code, error)

    def _start(self, config: GatewayConfig) -> None:
        """The start-up thread: wait for the buses, open telemetry, start the receive threads."""
        from .loop import build_gateway
        from .telemetry.publisher import NullTelemetry, make_telemetry
        from .wiring import open_buses

        try:
            def attempt_failed(n: int, error: str) -> None:
                self._start_status = f"waiting for the buses (attempt {n}): {error}"
                self._start_step_began = time.monotonic()
                if n == 1 or n % 10 == 0:
                    log.warning("%s", self._start_status)

            self._start_step_began = time.monotonic()
            buses = open_with_retry(lambda: open_buses(config), "buses", wait_s=config.bus_wait_s,
                                    stop=self._stop, on_attempt=attempt_failed)
            if buses is None:    # stopped while waiting
                return
            loop = build_gateway(config, buses[0], buses[1])
            loop.owns_buses = True
            self.loop = loop
            self._start_status = "opening telemetry"
            self._start_step_began = time.monotonic()
            try:
                self.telemetry = make_telemetry(config.telemetry, status_provider=loop.status)
            except UserError as exc:
                if config.telemetry.required:
                    raise
                log.error("telemetry off (telemetry.required is false): %s", exc)
                self.telemetry = NullTelemetry()
            loop.telemetry = self.telemetry
            apply_from_environment()   # GIL switch interval, gc.freeze, opt-in scheduling (gateway/realtime.py)
            loop.start()
        except BaseException as exc:  # handed to the supervisor, which exits with its code
            self._start_error = exc
        finally:
            self._wake.set()

    def _supervise(self, config: GatewayConfig, watchdog: float | None) -> int:
        starter = threading.Thread(target=self._start, args=(config,), name="start", daemon=True)
        starter.start()
        ready = False
        now = time.monotonic()
        next_watchdog = now if watchdog else float("inf")
        next_status = now + STATUS_PERIOD_S
        next_log = now + STATUS_LOG_PERIOD_S
        silent_since: float | None = None
        while True:
            self._wake.wait(max(0.0, min(next_watchdog, next_status, now + SUPERVISE_TICK_S) - time.monotonic()))
            self._wake.clear()
            now = time.monotonic()
            if self._stop.is_set():
                log.info("stop requested")
                return 0
            if not ready:
                if self._start_error is not None:
                    raise self._start_error
                if self.loop is not None and self.loop.alive():
                    ready = True
                    log.info("running: planner %s, vehicle %s, model %s, control cycle %s",
                             config.planner_bus.describe(), config.vehicle_bus.describe(),
                             self.loop.core.model_id or "none (pass-through)", control_build())
                    self.notifier.ready(status=f"running, model {self.loop.core.model_id or 'none'}")
            else:
                failure = self.loop.failure
                if failure is not None:
                    raise failure
                if not self.loop.alive():
                    log.error("a receive thread stopped; exiting so the service manager restarts the gateway")
                    return EXIT_INTERNAL
            if self._reload_requested and ready and (self._reloading is None or not self._reloading.is_alive()):
                self._reload_requested = False
                self.notifier.reloading()
                self._reloading = threading.Thread(target=self.reload, name="reload", daemon=True)
                self._reloading.start()
            if now >= next_watchdog:
                problem = self.loop.progress_problem(now) if ready else self._start_problem(now)
                if problem is None:
                    self.notifier.watchdog()
                    silent_since = None
                elif silent_since is None:
                    silent_since = now
                    log.error("watchdog not fed: %s", problem)
                next_watchdog = now + watchdog if watchdog else float("inf")
            if now >= next_status:
                line = status_line(self.loop.status()) if ready else self._start_status
                self.notifier.status(line)
                next_status = now + STATUS_PERIOD_S
                if ready and now >= next_log:
                    log.info("status: %s", line)
                    next_log = now + STATUS_LOG_PERIOD_S

    def _start_problem(self, now: float) -> str | None:
        if now - self._start_step_began > START_STEP_STALL_S:
            return f"start-up step '{self._start_status}' has not returned for {now - self._start_step_began:.0f} s"
        return None

    def _shutdown(self, code: int, error: UserError | None = None) -> None:
        """Close everything within STOP_DEADLINE_S; abandon (os._exit) whatever hangs."""
        deadline = time.monotonic() + STOP_DEADLINE_S
        self.notifier.stopping()
        self._stop.set()

        closed = [False]

        def close_all() -> None:
            buses_closed = True
            if self.loop is not None:
                buses_closed = self.loop.close(timeout=max(0.1, deadline - time.monotonic() - 0.3))
            if self.telemetry is not None:
                self.telemetry.close()
            closed[0] = buses_closed

        closer = threading.Thread(target=close_all, name="close", daemon=True)
        closer.start()
        closer.join(max(0.0, deadline - time.monotonic()))
        if closer.is_alive() or not closed[0]:
            log.error("shutdown: a bus or telemetry did not close within %.1f s; exiting without it",
                      STOP_DEADLINE_S)
            self.notifier.close()
            if error is not None:   # the CLI would have printed it; os._exit skips the CLI
                print(f"dbw-gateway run: error: {error}", file=sys.stderr)
            logging.shutdown()
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
        self.notifier.close()
        log.info("stopped")

    def reload(self) -> bool:
        """SIGHUP (in the reload thread): build everything new first, swap atomically; keep the old on error."""
        from .wiring import build_wiring

        try:
            new = load_config(self.config_path)
            _check_reloadable(self.loop.config, new)
            wiring = build_wiring(new)
        except UserError as exc:
            log.error("reload refused, keeping the running configuration: %s", exc)
            self.notifier.ready(status="reload refused, running the previous configuration")
            return False
        except Exception as exc:  # anything unexpected while building: still keep the old core
            log.error("reload failed, keeping the running configuration: %s: %s", type(exc).__name__,
                      first_line(exc))
            self.notifier.ready(status="reload failed, running the previous configuration")
            return False
        self.loop.swap(wiring)
        for warning in new.warnings:
            log.warning("%s", warning)
        log.info("reloaded %s: model %s", self.config_path, wiring.core.model_id or "none (pass-through)")
        self.notifier.ready(status=f"reloaded, model {wiring.core.model_id or 'none'}")
        return True


def _check_reloadable(old: GatewayConfig, new: GatewayConfig) -> None:
    if old.planner_bus != new.planner_bus or old.vehicle_bus != new.vehicle_bus:
        raise UserError(f"{new.path}: buses: changed; bus changes need a restart (systemctl restart dbw-gateway)")
    if old.telemetry != new.telemetry:
        raise UserError(f"{new.path}: telemetry: changed; telemetry changes need a restart")


def run(args: argparse.Namespace) -> int:
    return Daemon(args.config).run()
