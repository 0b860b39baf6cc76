"""Tapped delay line of feature vectors at period T: the TDNN's input [x(t), x(t−T), …, x(t−(m−1)T)].

Why a mirrored ring: the model wants one contiguous, tap-major float32 vector with the newest sample
first. Writing each sample twice (at slot h and h+taps of a 2·taps ring, with h moving down) keeps
`vector` a zero-copy view of contiguous memory, so a push costs two small slice writes and nothing is
allocated per cycle.

Timing policy (the model was trained on samples exactly T apart, so the line must not pretend):

* n = floor(dt/T + ½) with dt the time since the newest tap was started;
* n = 0 (dt < T/2: a duplicate or early frame): the new sample replaces the newest tap, whose time
  stays, so a run of early frames still advances the line;
* n = 1 (T/2 ≤ dt < 3T/2): the line shifts by one tap (normal jitter is absorbed here);
* 2 ≤ n ≤ 1 + MAX_FILLED_TAPS (one or two missed cycles): the missed taps are filled by linear
  interpolation between the previous and the new sample;
* a longer gap, time going backwards, or a non-finite value: the line resets and warms up again
  (`ready` is False until `taps` samples are held), so the model never sees a history with holes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

# Up to this many missed cycles are bridged by interpolation. Two cycles (0.1 s at T = 0.05 s) is
# also where the Dataspeed ECU's own 100 ms command timeout starts; beyond it the history is too
# different from what the model saw in training to fill in.
MAX_FILLED_TAPS = 2


class FeatureBuffer:
    """Fixed-size delay line of `taps` samples of `len(features)` values each."""

    def __init__(self, features: Sequence[str], taps: int, period_s: float):
        if taps < 1:
            raise ValueError(f"taps must be >= 1, got {taps}")
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.features: tuple[str, ...] = tuple(features)
        self.taps = int(taps)
        self.period_s = float(period_s)
        self.width = len(self.features)
        self._ring = np.zeros(2 * self.taps * self.width, dtype=np.float32)
        self._views = [self._ring[h * self.width:(h + self.taps) * self.width] for h in range(self.taps)]
        # slot h and its mirror h + taps as one (2, width) view: a sample is written by one assignment
        mirrored = self._ring.reshape(2, self.taps, self.width)
        self._slots = [mirrored[:, h] for h in range(self.taps)]
        self._head = 0            # slot of the newest sample
        self._count = 0           # samples held (saturates at taps)
        self._last_t = -math.inf
        self._last = [0.0] * self.width
        self._scratch = [0.0] * self.width

    @property
    def ready(self) -> bool:
        """True when the line holds `taps` consecutive samples."""
        return self._count >= self.taps

    @property
    def vector(self) -> np.ndarray:
        """Tap-major view [x(t), x(t−T), …] (length taps·width). Valid while `ready`; do not write."""
        return self._views[self._head]

    @property
    def latest(self) -> np.ndarray:
        """View of the newest sample (length width)."""
        start = self._head * self.width
        return self._ring[start:start + self.width]

    @property
    def samples(self) -> int:
        return self._count

    def reset(self) -> None:
        """Forget the history (warming up again)."""
        self._count = 0
        self._last_t = -math.inf

    def push(self, values: Sequence[float], now: float) -> bool:
        """Add the sample taken at `now` (s, monotonic); returns `ready`."""
        if len(values) != self.width:
            raise ValueError(f"expected {self.width} values, got {len(values)}")
        total = sum(values)
        if total - total != 0.0:       # NaN or ±inf somewhere (inf − inf and NaN − NaN are NaN)
            self.reset()
            return False
        dt = now - self._last_t
        if self._count == 0:
            self._write_new(values)
        elif not (dt >= 0.0):          # time went backwards (also NaN)
            self.reset()
            self._write_new(values)
        else:
            steps = math.floor(dt / self.period_s + 0.5)
            if steps == 0:
                # Replace the newest tap; its time stays, so a run of early frames still advances.
                self._write_slot(self._head, values)
                self._store_last(values)
                return self._count >= self.taps
            elif steps == 1:             # the usual case, inlined: _write_new + _store_last
                head = self._head = (self._head - 1) % self.taps
                self._slots[head][...] = values
                if self._count < self.taps:
                    self._count += 1
                self._last_t = now
                self._last[:] = values
                return self._count >= self.taps
            elif steps <= 1 + MAX_FILLED_TAPS:
                last, scratch = self._last, self._scratch
                for k in range(1, steps):
                    frac = k / steps
                    for i in range(self.width):
                        scratch[i] = last[i] + frac * (values[i] - last[i])
                    self._write_new(scratch)
                self._write_new(values)
            else:
                self.reset()
                self._write_new(values)
        self._last_t = now
        self._store_last(values)
        return self._count >= self.taps

    def _store_last(self, values: Sequence[float]) -> None:
        self._last[:] = values

    def _write_new(self, values: Sequence[float]) -> None:
        self._head = (self._head - 1) % self.taps
        self._write_slot(self._head, values)
        if self._count < self.taps:
            self._count += 1

    def _write_slot(self, slot: int, values: Sequence[float]) -> None:
        self._slots[slot][...] = values       # both copies, broadcast in one numpy call
