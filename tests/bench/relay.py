"""The floor of the frame-in → frame-out figures: a bare relay with the gateway's shape and none of
its work. One receive thread per bus, `recv` → `send` on the other bus, no decode, no model, no
telemetry. In-process (`BareRelay`) and as its own process over python-can-remote
(`python tests/bench/relay.py PLANNER_URL VEHICLE_URL`, prints READY when both threads run, stops
on SIGTERM), with the same process levers as the daemon it is compared with (DBW_GATEWAY_REALTIME).
"""

from __future__ import annotations

import signal
import sys
import threading
from pathlib import Path

import can

REPO = Path(__file__).resolve().parents[2]
RX_TIMEOUT_S = 0.1   # as the gateway's receive threads


class BareRelay:
    """Forward every frame both ways, one thread per bus."""

    def __init__(self, planner: can.BusABC, vehicle: can.BusABC):
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._run, args=(a, b), daemon=True)
                         for a, b in ((planner, vehicle), (vehicle, planner))]

    def _run(self, source: can.BusABC, target: can.BusABC) -> None:
        while not self._stop.is_set():
            msg = source.recv(RX_TIMEOUT_S)
            if msg is not None:
                target.send(msg, timeout=0.0)

    def start(self) -> None:
        for thread in self._threads:
            thread.start()

    def close(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(2.0)


def main(argv: list[str]) -> int:
    sys.path.insert(0, str(REPO))
    from dbw_gateway.realtime import apply_from_environment

    planner, vehicle = (can.Bus(interface="remote", channel=url) for url in argv[:2])
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    apply_from_environment()
    relay = BareRelay(planner, vehicle)
    relay.start()
    print("READY", flush=True)
    while not stop.wait(0.5):
        pass
    relay.close()
    for bus in (planner, vehicle):
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
