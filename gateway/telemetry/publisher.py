"""The gateway's Zenoh publisher: per-cycle records, a periodic status and a status queryable.

The control path only appends to a bounded queue (`publish_cycle`); serialising and `put` happen
in a background thread, so a slow, absent or broken subscriber can never delay a steering command.
The sender polls the queue every `flush_period_s` instead of being woken per record: waking a
thread costs the caller ~20 µs (futex + GIL hand-over, tests/bench/bench_telemetry.py), a copy and
an append ~3 µs; the price is up to one poll period of extra telemetry latency.
When the queue is full the oldest record is dropped and counted (subscribers see the dropped
records as a gap in `seq`, and the status reports `drops`).
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable, Mapping
from typing import Any

import zenoh

from . import schema
from .settings import TelemetrySettings
from .zenoh_session import open_session

logger = logging.getLogger(__name__)

DEFAULT_QUEUE_SIZE = 256   # 5 s of 50 Hz commands: rides out a stalled sender without unbounded memory
DEFAULT_FLUSH_PERIOD_S = 0.002   # sender poll period: ≤ 2 ms added latency, ~500 cheap wake-ups/s
# Zenoh's session close does not wait for its transmit queue: give the last puts this long to leave.
CLOSE_LINGER_S = 0.05

StatusProvider = Callable[[], Mapping[str, Any]]


class DropOldestQueue:
    """Bounded FIFO between one producer and one consumer; when full, the oldest item goes.

    Dropping the oldest (not the newest) keeps what subscribers see as current as possible.
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"queue capacity must be >= 1, got {capacity}")
        self.capacity = capacity
        self.dropped = 0
        self._items: deque[Any] = deque()
        self._lock = threading.Lock()

    def push(self, item: Any) -> None:
        with self._lock:
            if len(self._items) >= self.capacity:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)

    def pop_all(self) -> list[Any]:
        with self._lock:
            items = list(self._items)
            self._items.clear()
        return items

    def __len__(self) -> int:
        return len(self._items)


class TelemetryPublisher:
    """Publishes `<base>/cycle` records and the `<base>/status`; answers queries on `<base>/status`.

    `status_provider()` returns the gateway's counters (frames_in, …, passthrough, model_id and a
    `config` summary); it is called from the sender thread and from Zenoh's query thread, so it
    must only read. The publisher adds the envelope (v, seq, session) and its own counters.
    """

    def __init__(self, settings: TelemetrySettings, status_provider: StatusProvider | None = None, *,
                 queue_size: int = DEFAULT_QUEUE_SIZE, flush_period_s: float = DEFAULT_FLUSH_PERIOD_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.settings = settings
        self.cycle_key = f"{settings.base_key}/cycle"
        self.status_key = f"{settings.base_key}/status"
        self.session_id = uuid.uuid4().hex[:16]
        self._status_provider = status_provider
        self._clock = clock
        self._opened = clock()
        self._queue = DropOldestQueue(queue_size)
        self._flush_period_s = flush_period_s
        self._wake = threading.Event()   # set only by close()
        self._stop = False
        self._closed = False
        self._close_lock = threading.Lock()
        self._cycle_seq = 0          # next seq handed out on the caller's thread
        self._status_seq = 0
        self._reply_seq = 0
        self._published = 0          # every put: cycle records and statuses
        self._cycles_published = 0
        self._put_errors = 0
        self._last_put = -math.inf
        self._provider_failed = False

        self._session = open_session(settings.mode, settings.listen, settings.connect,
                                     settings.multicast_scouting, settings.zenoh_config)
        try:
            json_enc = zenoh.Encoding.APPLICATION_JSON
            self._cycle_pub = self._session.declare_publisher(
                self.cycle_key, encoding=json_enc, congestion_control=zenoh.CongestionControl.DROP,
                express=False)
            self._status_pub = self._session.declare_publisher(
                self.status_key, encoding=json_enc, congestion_control=zenoh.CongestionControl.DROP)
            self._queryable = self._session.declare_queryable(self.status_key, self._on_query)
        except BaseException:
            self._session.close()
            raise
        self._thread = threading.Thread(target=self._run, name="telemetry-sender", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ the control path's side

    def publish_cycle(self, record: Mapping[str, Any]) -> None:
        """Queue one cycle record and return at once (never blocks on the network).

        Called from one thread (the loop's command path): `seq` is handed out without a lock.
        """
        if self._closed:
            return
        seq = self._cycle_seq
        self._cycle_seq = seq + 1
        self._queue.push((seq, dict(record)))   # a copy: the caller may reuse its dict

    # ------------------------------------------------------------------------------- status

    def stats(self) -> dict[str, Any]:
        """The publisher's own counters."""
        return {"published": self._published, "cycles_published": self._cycles_published,
                "dropped": self._queue.dropped,
                "put_errors": self._put_errors, "queued": len(self._queue),
                "queue_size": self._queue.capacity, "cycle_seq": self._cycle_seq}

    def has_subscribers(self) -> bool:
        """True once some Zenoh subscriber matches the cycle key (tools use it to start cleanly)."""
        if self._closed:
            return False
        status: Any = self._cycle_pub.matching_status   # zenoh's stubs type it loosely
        return bool(status.matching)

    def status(self, seq: int) -> dict[str, Any]:
        """A status record: envelope, clocks, the provider's fields, our counters, config summary."""
        now = self._clock()
        record: dict[str, Any] = {"v": schema.SCHEMA_VERSION, "seq": seq, "session": self.session_id,
                                  "t": now, "unix_time": time.time(), "uptime_s": now - self._opened}
        provided: dict[str, Any] = {}
        if self._status_provider is not None:
            try:
                provided = dict(self._status_provider())
            except Exception as exc:   # the provider is the gateway's code: report, never die
                provided = {"status_error": f"{type(exc).__name__}: {exc}"}
                if not self._provider_failed:
                    self._provider_failed = True
                    logger.exception("telemetry status provider failed")
        gateway_config = provided.pop("config", None)
        record.update(provided)
        stats = self.stats()
        record["drops"] = stats["dropped"]
        record["telemetry"] = stats
        record["config"] = {"gateway": gateway_config, "telemetry": self._config_summary()}
        # the envelope wins over anything the provider returned
        record.update(v=schema.SCHEMA_VERSION, seq=seq, session=self.session_id)
        return record

    def _config_summary(self) -> dict[str, Any]:
        s = self.settings
        return {"mode": s.mode, "listen": list(s.listen), "connect": list(s.connect),
                "multicast_scouting": s.multicast_scouting, "status_period_s": s.status_period_s,
                "keys": {"cycle": self.cycle_key, "status": self.status_key}}

    def _on_query(self, query: zenoh.Query) -> None:
        """Zenoh's thread: answer with a fresh status (its own seq counter: replies, not the stream)."""
        try:
            seq = self._reply_seq
            self._reply_seq = seq + 1
            query.reply(self.status_key, schema.encode(self.status(seq)),
                        encoding=zenoh.Encoding.APPLICATION_JSON)
        except Exception:
            logger.exception("telemetry: answering a status query failed")

    # ------------------------------------------------------------------------------- sender

    def _run(self) -> None:
        period = self.settings.status_period_s
        next_status = time.monotonic() + period  # a status at open would reach nobody yet
        while True:
            self._wake.wait(min(self._flush_period_s, max(0.0, next_status - time.monotonic())))
            self._send_cycles()
            if self._stop:
                break
            now = time.monotonic()
            if now >= next_status:
                self._put(self._status_pub, self.status(self._status_seq))
                self._status_seq += 1
                next_status = max(next_status + period, now)
        self._send_cycles()                     # whatever was queued before close()

    def _send_cycles(self) -> None:
        session_id = self.session_id
        version = schema.SCHEMA_VERSION
        for seq, record in self._queue.pop_all():
            out: dict[str, Any] = {"v": version, "seq": seq, "session": session_id}
            out.update(record)
            out.update(v=version, seq=seq, session=session_id)
            if self._put(self._cycle_pub, out):
                self._cycles_published += 1
            time.sleep(0)   # hand the GIL back between records: a backlog must not stall the control thread

    def _put(self, publisher: zenoh.Publisher, record: Mapping[str, Any]) -> bool:
        try:
            publisher.put(schema.encode(record))
        except Exception as exc:   # a Zenoh error must not stop telemetry; count it
            self._put_errors += 1
            if self._put_errors == 1:
                logger.warning("telemetry: put on %s failed: %s", publisher.key_expr, exc)
            return False
        self._published += 1
        self._last_put = time.monotonic()
        return True

    # ------------------------------------------------------------------------------- close

    def close(self) -> None:
        """Flush what is queued, undeclare, close the session. Idempotent; returns within ~1 s."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        self._stop = True
        self._wake.set()
        self._thread.join(timeout=1.0)
        linger = self._last_put + CLOSE_LINGER_S - time.monotonic()
        if linger > 0:
            time.sleep(linger)
        for entity in (self._queryable, self._cycle_pub, self._status_pub):
            with contextlib.suppress(Exception):   # already gone with the session
                entity.undeclare()
        self._session.close()

    def __enter__(self) -> TelemetryPublisher:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


class NullTelemetry:
    """The publisher's interface doing nothing: lockstep simulation runs, telemetry disabled."""

    session_id = ""
    cycle_key = ""
    status_key = ""

    def publish_cycle(self, record: Mapping[str, Any]) -> None:
        pass

    def stats(self) -> dict[str, Any]:
        return {"published": 0, "cycles_published": 0, "dropped": 0, "put_errors": 0, "queued": 0,
                "queue_size": 0, "cycle_seq": 0}

    def has_subscribers(self) -> bool:
        return False

    def close(self) -> None:
        pass

    def __enter__(self) -> NullTelemetry:
        return self

    def __exit__(self, *exc_info: object) -> None:
        pass


def make_telemetry(settings: TelemetrySettings, status_provider: StatusProvider | None = None,
                   **kwargs: Any) -> TelemetryPublisher | NullTelemetry:
    """The publisher, or NullTelemetry when the config says `telemetry.enabled: false`."""
    if not settings.enabled:
        return NullTelemetry()
    return TelemetryPublisher(settings, status_provider, **kwargs)
