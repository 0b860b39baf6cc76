"""The lockstep runner's buses: python-can's virtual bus, an empty non-blocking read answered at once.

A lockstep run reads each bus until it is empty, so about half of its reads find nothing. python-can
answers such a read (`recv(0)`) inside a timed `queue.get` that raises and catches `queue.Empty`,
about 1.8 µs a read, some 5 % of a single-track run (docs/performance.md). `LockstepBus.recv(0)`
looks at the queue first and returns None when nothing waits. Everything else is python-can's
`VirtualBus`: every frame is sent through its per-receiver copy and queue and read through
`BusABC.recv` (filters, logging), and a read that may wait goes to python-can as it is. A frame
sent as a plain `can.Message` (the gateway's own commands) is sent as a `SimFrame` with the same
fields, whose per-receiver copy is cheap (gateway/sim/frames.py); the gateway's code is unchanged.
"""

from __future__ import annotations

from can.interfaces.virtual import VirtualBus
from can.message import Message

from .frames import SimFrame


class LockstepBus(VirtualBus):
    """A python-can virtual bus (same channels, same frames) whose empty `recv(0)` costs one look."""

    def send(self, msg: Message, timeout: float | None = None) -> None:
        super().send(msg if type(msg) is SimFrame else SimFrame.copy_of(msg), timeout)

    def recv(self, timeout: float | None = None) -> Message | None:
        if timeout == 0.0 and not self.queue.qsize():
            self._check_if_open()       # a closed bus still raises, as python-can's read does
            return None
        return super().recv(timeout)
