"""Off the control path: refresh the online estimates and keep the state file, once a second.

Why a thread of its own: the online estimators' numpy work (a few ms per refresh) and a state-file
save (an fsync) must never delay a command or the watchdog. The receive threads only queue each grid
sample for the estimators (one list append, under the loop's core lock); this thread writes the
queued samples into the windows and copies them under the same lock (about 40 µs for a second of
samples at load 2.6, against 2 µs per command saved), computes outside it and publishes the verdict
with one attribute assignment that the control path reads per command. In lockstep runs (no threads) the estimators refresh in
line on simulated time instead (`poll`, from `GatewayLoop.poll`).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING

from .core import GatewayCore
from .state import StateStore

if TYPE_CHECKING:
    from .wiring import Wiring

log = logging.getLogger(__name__)

REFRESH_PERIOD_S = 1.0      # how often the thread refreshes (each estimator computes every 5 s of data)
ONLINE = "online"           # the core's section of the state file
ADAPTATION = "adaptation"   # the supervisor's (gateway/adaptation.py: g, its evidence, the guard's baseline)


def state_store(wiring: Wiring) -> StateStore:
    """The state file of this wiring's (model, vehicle) pair, loaded."""
    config = wiring.config
    sha = config.model.sha256 if config.model is not None else None
    store = StateStore(config.state.path, model_sha256=sha, vehicle_id=config.telemetry.vehicle_id)
    store.load()
    return store


def restore(core: GatewayCore, store: StateStore) -> None:
    """Give a new core the estimates (and its supervisor the gain) the state file holds for its model
    and vehicle."""
    section = store.section(ONLINE)
    if section:
        core.online.from_state(section)
    supervisor_restore = getattr(core.supervisor, "restore", None)
    section = store.section(ADAPTATION)
    if section and callable(supervisor_restore) and not supervisor_restore(section):
        log.warning("state file %s: the adaptation section does not parse: g starts fresh", store.path)


def _remember(core: GatewayCore, store: StateStore) -> None:
    """Copy the core's learnt state into the store (call under the loop's lock: the supervisor's
    state is written by the receive thread)."""
    store.update(ONLINE, core.online.to_state())
    supervisor_state = getattr(core.supervisor, "state", None)
    if callable(supervisor_state):
        store.update(ADAPTATION, supervisor_state())


class Housekeeping:
    """Refreshes `core.online` and saves the state store; `lock` is the loop's core lock."""

    def __init__(self, lock: threading.Lock, core_of: Callable[[], GatewayCore], store: StateStore):
        self._lock = lock
        self._core_of = core_of
        self.store = store
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Refresh from this thread from now on (the estimators stop refreshing in line)."""
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="housekeeping", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def step(self) -> None:
        """One refresh and, when due, a save (the thread's body; tests call it directly)."""
        with self._lock:
            core = self._core_of()
            online = core.online
            snapshot = online.snapshot()
            _remember(core, self.store)
        online.refresh(snapshot)
        self.store.update(ONLINE, online.to_state())
        self.store.save_due()

    def poll(self) -> None:
        """Lockstep (no threads, the caller's thread): refresh in line when due on grid time."""
        if self._thread is not None:
            return
        online = self._core_of().online
        if online.refresh_due():
            online.refresh(online.snapshot())

    def flush(self) -> None:
        """Final save (shutdown): the latest estimates, whatever the save period."""
        with self._lock:
            _remember(self._core_of(), self.store)
        self.store.save()

    def swap(self, old: GatewayCore, new: GatewayCore, store: StateStore) -> StateStore | None:
        """A reload: keep the running estimators when model and vehicle stay, else the new pair's file.

        `store` is the new wiring's (loaded before the lock). Called under the loop's lock, before the
        new wiring is installed. Returns the previous pair's store for the caller to save after
        releasing the lock (None when the pair stays).
        """
        same_pair = store.key == self.store.key and store.path == self.store.path
        if same_pair and old.online.period_s == new.online.period_s and \
                old.online.model_tau_s == new.online.model_tau_s:
            old.online.settings = new.online.settings
            old.online.reason = old.online.verdict()
            new.online = old.online
            old_state = getattr(old.supervisor, "state", None)
            new_restore = getattr(new.supervisor, "restore", None)
            if callable(old_state) and callable(new_restore):
                new_restore(old_state())      # the learnt g carries over a reload of the same pair
            return None
        _remember(old, self.store)
        previous = self.store
        restore(new, store)
        self.store = store
        return previous

    def _run(self) -> None:
        while not self._stop.wait(REFRESH_PERIOD_S):
            try:
                self.step()
            except Exception:  # housekeeping must never take the gateway down; logged, retried
                log.exception("housekeeping failed")

