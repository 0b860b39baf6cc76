"""Online estimates kept while the gateway runs (shadow or on): the actuator delay and the model's fit.

Why: the model was trained for one car's delay τ and error; the gateway must find out on *this* car
whether both still hold, and stay out (pass-through) when they do not, before anyone is asked to
trust the correction. Two pure estimators, fed once per model-grid cycle by the core with O(1) ring
writes; the numpy work runs in `refresh()`, which the loop calls off the control path (the daemon's
housekeeping thread) or, in a lockstep simulation, from the loop's poll every `compute_every_s` of
grid time (`refresh_due`).

* `DelayEstimator`, like openpilot's lagd: the delay between the command the actuator received (u,
  which is u2 in shadow mode) and the measured angle θ, as the peak of their masked normalised
  cross-correlation over a sliding window. Only excited samples count (speed above a floor and the
  command moving faster than a floor: a still wheel says nothing about delay); an estimate needs a
  minimum of such samples; the peak is refined between grid samples by a parabola; its confidence is
  the peak correlation, accepted at ≥ DELAY_MIN_NCC; the search is clamped to [0, DELAY_MAX_S].
* `FitMonitor`: the paper's CC and CE (eqs. 6, 7) of the prediction ê(t) against the error that then
  happened at t + τ (the residual monitor's pairing: the error realised then plus the correction
  applied at t, i.e. what the error would have been without it), over the last minutes.

`OnlineMonitor` holds both, judges them against the configured tolerances (`OnlineSettings`) and
gives the core a pass-through reason: `delay_mismatch` (a confident online delay differs from the
model's τ by more than the tolerance) or `fit_low` (CE below the floor). Its `to_state()` /
`from_state()` round-trip the estimates through the state file (gateway/state.py).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

# ------------------------------------------------------------------------------- named defaults

# Sliding window of the delay estimate. openpilot's lagd uses 60–300 s; 120 s holds a few minutes'
# worth of excited samples on a winding road at 20 Hz (2,400 grid samples, 19 kB of float64).
DELAY_WINDOW_S = 120.0
# An estimate only after this much excited data (lagd: 25–30 s of okay samples).
DELAY_MIN_EXCITED_S = 25.0
# Excitation: above a walking pace (at standstill the EPS fights tyre scrub and tracks differently,
# and parking manoeuvres are not the loop the model compensates) ...
DELAY_MIN_SPEED_M_S = 3.0
# ... and the command moving at ≥ 0.1 rad/s (5.7 °/s of steering wheel, several 0.1° DBC quanta per
# 50 ms grid sample): a still or barely moving command has no feature to align in time.
DELAY_MIN_COMMAND_RATE_RAD_S = 0.1
# Lags searched: 0 … 1 s, five times the Dataspeed kit's 0.2 s and beyond any EPS; a peak past it is
# the planner's own periodicity, not the actuator (lagd sanity-caps at 3 s for lateral acceleration,
# which lags the wheel by the tyre and chassis dynamics as well).
DELAY_MAX_S = 1.0
# Lags are searched in steps of 10 ms (the measured angle interpolated between grid samples), then
# the peak is refined by a parabola: a resolution finer than the 10 ms the estimate is judged by.
DELAY_LAG_STEP_S = 0.01
# The estimate is the median of the last this many accepted window estimates (one minute at a
# refresh every 5 s; lagd block-averages its windows too): near its top the NCC is flat (0.9997 over
# 30 ms on the simulator's ECU) and a single window's peak can flip between neighbouring maxima.
DELAY_HISTORY = 12
# Confidence needed to accept a window's peak (lagd's min_ncc).
DELAY_MIN_NCC = 0.95
# The numpy work runs this often (the ring writes run every grid cycle).
COMPUTE_EVERY_S = 5.0

# Fit window: "the last minutes" (paper's Table II used 5,989 samples ≈ 5 min at T = 0.05 s).
FIT_WINDOW_S = 180.0
# CC/CE only over at least this much paired data ...
FIT_MIN_SAMPLES_S = 30.0
# ... and only while the error itself moves: CE's denominator is the error's variance, and below a
# 0.01 rad (0.57°, about six 0.1° DBC quanta) standard deviation it is quantisation, not steering.
FIT_MIN_TARGET_STD_RAD = 0.01

# Pass-through tolerances (config `online:`; defaults with their reasons):
# The model predicts ê(t+τ) for its τ; a delay off by 0.1 s shifts the correction of a 0.5 Hz
# oscillation by 18°, beyond what the paper's lead can absorb. The estimate reads the effective delay,
# which sits above the transport delay by the actuator's lag, rate limit and backlash: on the
# simulator's ECU (0.2 s transport, model τ 0.2 s) it reads 0.23–0.245 s over a 230 s drive (the
# offline Fig. 7 analysis: 0.22 s). 1.5 T = 0.075 s keeps that car in, and catches a plant 0.1 s slower
# than the model (0.35 s transport reads 0.39 s).
DEFAULT_DELAY_TOLERANCE_S = 0.075
# CE ≥ 0.5: the model explains at least half of this car's error variance. The paper's TDNN reached
# CE > 0.9 on its own car's held-out data; a model that explains less than half on this car was fitted
# to another one (a foreign plant's model made most cases worse) and needs `calibrate`.
DEFAULT_MIN_CE = 0.5

DELAY_MISMATCH = "delay_mismatch"
FIT_LOW = "fit_low"
REASONS = (DELAY_MISMATCH, FIT_LOW)


@dataclass(frozen=True)
class OnlineSettings:
    """The config's `online:` section (SI)."""

    delay_tolerance_s: float = DEFAULT_DELAY_TOLERANCE_S
    min_ce: float = DEFAULT_MIN_CE


# ------------------------------------------------------------------------------- helpers


class _Ring:
    """Fixed-size float64 columns written one row per grid cycle; `ordered()` copies oldest first.

    numpy rather than lists: a row write is about 0.6 µs on the control path and the copy for a
    refresh a few µs under the loop's lock (Python lists: 0.8 µs and 0.4 ms).
    """

    def __init__(self, size: int, columns: int):
        self.size = size
        self.data = np.full((size, columns), np.nan)
        self.next = 0
        self.count = 0

    def add(self, *row: float) -> None:
        self.data[self.next] = row
        self.next = (self.next + 1) % self.size
        if self.count < self.size:
            self.count += 1

    def ordered(self) -> np.ndarray:
        """The rows held, oldest first (a copy: safe to use while add() continues)."""
        if self.count < self.size:
            return self.data[:self.count].copy()
        return np.concatenate((self.data[self.next:], self.data[:self.next]))

    def clear(self) -> None:
        self.data[:] = np.nan
        self.next = 0
        self.count = 0


def parabolic_peak(values: np.ndarray, index: int) -> float:
    """Sub-sample position of a peak at `index` from the parabola through it and its neighbours."""
    if 0 < index < len(values) - 1:
        left, centre, right = values[index - 1], values[index], values[index + 1]
        curvature = left - 2.0 * centre + right
        if curvature < 0.0:
            return index + 0.5 * (left - right) / curvature
    return float(index)


def masked_ncc(command: np.ndarray, measured: np.ndarray, mask: np.ndarray, lags: np.ndarray,
               times: np.ndarray | None = None, period_s: float = math.nan) -> np.ndarray:
    """NCC(L) of command(i) and measured(i + L) over the i where mask(i) holds, for each lag L.

    Lags are in samples and may be fractional: measured(i + L) is then interpolated linearly between
    its two neighbouring samples (the 50 ms grid is coarse against a 0.2 s delay; a parabola through
    whole-sample lags is biased by the asymmetric peak an actuator lag makes). Each lag's Pearson
    correlation uses its own set of pairs (lagd's masked NCC): every value finite and, given `times`,
    the samples used the right number of grid periods apart in time too (a missed grid cycle shifts
    the indices). NaN where fewer than 3 pairs or no variance.
    """
    n = len(command)
    out = np.full(len(lags), np.nan)
    for j, lag in enumerate(lags):
        k = math.floor(lag + 1e-9)
        frac = float(lag) - k
        upper = k + 1 if frac > 1e-9 else k          # the furthest sample used
        if n - upper < 3:
            continue
        m = n - upper
        a = command[:m]
        b = measured[k:k + m]
        if upper > k:
            b = (1.0 - frac) * b + frac * measured[upper:upper + m]
        ok = mask[:m] & np.isfinite(a) & np.isfinite(b)
        if times is not None:
            ok &= np.abs(times[upper:upper + m] - times[:m] - upper * period_s) < 0.5 * period_s
        if np.count_nonzero(ok) < 3:
            continue
        a = a[ok] - a[ok].mean()
        b = b[ok] - b[ok].mean()
        denom = math.sqrt(float(np.dot(a, a)) * float(np.dot(b, b)))
        if denom > 0.0:
            out[j] = float(np.dot(a, b)) / denom
    return out


# ------------------------------------------------------------------------------- delay


@dataclass(frozen=True)
class DelayEstimate:
    delay_s: float          # the last accepted estimate, s (NaN until one was accepted, or restored)
    confidence: float       # peak NCC of the last computation (0 when there was too little data)
    excited_s: float        # excited data in the window, s
    accepted: bool          # the last computation's peak was accepted (and set delay_s)


class DelayEstimator:
    """Actuator delay from (u, θ) on the model grid. See the module docstring."""

    def __init__(self, period_s: float, *, window_s: float = DELAY_WINDOW_S,
                 min_excited_s: float = DELAY_MIN_EXCITED_S, min_speed_m_s: float = DELAY_MIN_SPEED_M_S,
                 min_command_rate_rad_s: float = DELAY_MIN_COMMAND_RATE_RAD_S,
                 max_delay_s: float = DELAY_MAX_S, min_ncc: float = DELAY_MIN_NCC):
        if not (period_s > 0.0 and window_s > max_delay_s > 0.0):
            raise ValueError("need period_s > 0 and window_s > max_delay_s > 0")
        self.period_s = float(period_s)
        self.min_excited_s = float(min_excited_s)
        self.min_speed_m_s = float(min_speed_m_s)
        self.min_command_rate_rad_s = float(min_command_rate_rad_s)
        self.max_lag = max(1, math.floor(max_delay_s / period_s + 0.5))      # grid samples
        steps = max(2, math.floor(max_delay_s / DELAY_LAG_STEP_S + 0.5))
        self.lag_step_s = max_delay_s / steps
        self._lags = np.arange(steps + 1) * (self.lag_step_s / period_s)     # in grid samples
        self.min_ncc = float(min_ncc)
        # rows: t, u, θ, excited, age of θ (s since its report arrived)
        self._ring = _Ring(max(self.max_lag + 3, math.ceil(window_s / period_s)), 5)
        # add()ed samples not yet in the ring, flat (5 values each): a tuple per sample would be one
        # more object for the garbage collector to count per cycle
        self._pending: list[float] = []
        self._t_prev = math.nan
        self._u_prev = math.nan
        self._history: deque[float] = deque(maxlen=DELAY_HISTORY)
        self.estimate = DelayEstimate(math.nan, 0.0, 0.0, False)

    def restore(self, delay_s: float, confidence: float) -> None:
        """A previous drive's estimate (state file): reported until this drive's own replace it."""
        self._history.clear()
        if math.isfinite(delay_s):
            self._history.append(delay_s)
        self.estimate = DelayEstimate(delay_s, confidence, 0.0, False)

    def reset(self) -> None:
        """Forget the samples (the estimate stays: it describes the car, not the window)."""
        self._pending.clear()
        self._ring.clear()
        self._t_prev = math.nan
        self._u_prev = math.nan

    def add(self, t: float, command: float, measured: float, speed: float, measured_age_s: float = 0.0) -> None:
        """One grid sample at grid time t (s): command sent (rad), the latest measured angle (rad) and
        how old its report was (s), speed (m/s).

        The age matters: the gateway samples the latest report, on average half a report period old,
        so the lag between the command and the *sampled* angle is the actuator's delay plus that age.
        The estimate subtracts the mean age, so it is the delay to the angle's own report time, the
        one a model trained on logs (`analyze delay`, `calibrate`) calls τ.

        On the control path this only queues the sample (one list append); the next `snapshot()`
        (the housekeeping thread, under the loop's lock) writes the queue into the window in order,
        exactly as one write per sample would have (`_write`).
        """
        pending = self._pending
        pending.extend((t, command, measured, speed, measured_age_s))
        if len(pending) >= 5 * self._ring.size:      # nobody snapshots (a bench, a test): bounded anyway
            self._flush()

    def _flush(self) -> None:
        pending = self._pending
        for i in range(0, len(pending), 5):
            self._write(pending[i], pending[i + 1], pending[i + 2], pending[i + 3], pending[i + 4])
        pending.clear()

    def _write(self, t: float, command: float, measured: float, speed: float, measured_age_s: float) -> None:
        """One sample into the window: the command rate since the previous one decides `excited`."""
        dt = t - self._t_prev
        rate = (command - self._u_prev) / dt if dt > 0.0 else math.nan
        self._t_prev = t
        self._u_prev = command
        known = math.isfinite(measured_age_s) and math.isfinite(measured)
        excited = 1.0 if (known and abs(speed) >= self.min_speed_m_s
                          and abs(rate) >= self.min_command_rate_rad_s) else 0.0
        self._ring.add(t, command, measured, excited, measured_age_s if known else 0.0)

    def snapshot(self) -> np.ndarray:
        """Copy of the window (rows t, u, θ, excited), for compute() off the control path."""
        self._flush()
        return self._ring.ordered()

    def compute(self, rows: np.ndarray) -> DelayEstimate:
        """Masked NCC over the snapshot; keeps the last accepted delay when this one is not."""
        period = self.period_s
        excited_s = float(np.count_nonzero(rows[:, 3] > 0.5)) * period if len(rows) else 0.0
        previous = self.estimate.delay_s
        if excited_s < self.min_excited_s:
            self.estimate = DelayEstimate(previous, 0.0, excited_s, False)
            return self.estimate
        mask = rows[:, 3] > 0.5
        ncc = masked_ncc(rows[:, 1], rows[:, 2], mask, self._lags, rows[:, 0], period)
        if not np.any(np.isfinite(ncc)):
            self.estimate = DelayEstimate(previous, 0.0, excited_s, False)
            return self.estimate
        peak = int(np.nanargmax(ncc))
        confidence = float(ncc[peak])
        filled = np.where(np.isfinite(ncc), ncc, -1.0)
        mean_age = float(np.mean(rows[mask, 4]))
        top = len(self._lags) - 1
        lag_s = min(max(parabolic_peak(filled, peak) * self.lag_step_s - mean_age, 0.0), top * self.lag_step_s)
        accepted = confidence >= self.min_ncc and 0 < peak < top
        if accepted:
            self._history.append(float(lag_s))
            previous = float(np.median(self._history))
        self.estimate = DelayEstimate(previous, confidence, excited_s, accepted)
        return self.estimate


# ------------------------------------------------------------------------------- fit


@dataclass(frozen=True)
class FitEstimate:
    cc: float               # eq. (6), NaN until judged
    ce: float               # eq. (7), NaN until judged
    samples_s: float        # paired data in the window, s
    target_std_rad: float   # standard deviation of the realised error, rad


def fit_scores(prediction: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """(CC, CE) of eqs. (6), (7): H_pre = prediction, H_get = target. NaN without variance."""
    p = prediction - prediction.mean()
    g = target - target.mean()
    sp = float(np.dot(p, p))
    sg = float(np.dot(g, g))
    cc = float(np.dot(p, g)) / math.sqrt(sp * sg) if sp > 0.0 and sg > 0.0 else math.nan
    miss = prediction - target
    ce = 1.0 - float(np.dot(miss, miss)) / sg if sg > 0.0 else math.nan
    return cc, ce


class FitMonitor:
    """CC and CE of ê(t) against the error realised at t + τ, over FIT_WINDOW_S."""

    def __init__(self, period_s: float, *, window_s: float = FIT_WINDOW_S,
                 min_samples_s: float = FIT_MIN_SAMPLES_S, min_target_std_rad: float = FIT_MIN_TARGET_STD_RAD):
        self.period_s = float(period_s)
        self.min_samples_s = float(min_samples_s)
        self.min_target_std_rad = float(min_target_std_rad)
        self._ring = _Ring(max(3, math.ceil(window_s / period_s)), 2)    # prediction, target
        self._pending: list[float] = []    # add()ed pairs not yet in the ring, flat (as the delay's)
        self.estimate = FitEstimate(math.nan, math.nan, 0.0, math.nan)

    def reset(self) -> None:
        self._pending.clear()
        self._ring.clear()
        self.estimate = FitEstimate(math.nan, math.nan, 0.0, math.nan)

    def add(self, prediction: float, target: float) -> None:
        """A pair: ê made τ ago, and the error it should have predicted (both rad). NaN pairs skipped.
        Queued like `DelayEstimator.add`: the next snapshot writes it into the window."""
        if prediction == prediction and target == target:
            pending = self._pending
            pending.extend((prediction, target))
            if len(pending) >= 2 * self._ring.size:
                self._flush()

    def _flush(self) -> None:
        pending, add = self._pending, self._ring.add
        for i in range(0, len(pending), 2):
            add(pending[i], pending[i + 1])
        pending.clear()

    def snapshot(self) -> np.ndarray:
        self._flush()
        return self._ring.ordered()

    def compute(self, rows: np.ndarray) -> FitEstimate:
        samples_s = len(rows) * self.period_s
        if len(rows) < 3:
            self.estimate = FitEstimate(math.nan, math.nan, samples_s, math.nan)
            return self.estimate
        target_std = float(np.std(rows[:, 1]))
        if samples_s < self.min_samples_s or target_std < self.min_target_std_rad:
            self.estimate = FitEstimate(math.nan, math.nan, samples_s, target_std)
            return self.estimate
        cc, ce = fit_scores(rows[:, 0], rows[:, 1])
        self.estimate = FitEstimate(cc, ce, samples_s, target_std)
        return self.estimate


# ------------------------------------------------------------------------------- the monitor


class OnlineMonitor:
    """Both estimators for one model (its τ), their verdict, and their state-file round trip."""

    def __init__(self, period_s: float, model_tau_s: float | None,
                 settings: OnlineSettings | None = None, *, compute_every_s: float = COMPUTE_EVERY_S):
        self.settings = settings or OnlineSettings()
        self.period_s = float(period_s)
        self.model_tau_s = model_tau_s
        self.compute_every_s = float(compute_every_s)
        self.delay = DelayEstimator(period_s)
        self.fit = FitMonitor(period_s)
        self.reason = ""              # "" | delay_mismatch | fit_low (read by the core per command)
        self._last_t = -math.inf      # grid time of the last tick
        self._next_refresh = -math.inf
        self.refreshes = 0

    def tick(self, t: float, command_sent: float, measured: float, speed: float,
             prediction_then: float, target_now: float, measured_age_s: float = 0.0) -> None:
        """One grid cycle: two queue appends (the window writes happen at `snapshot`, the numpy work
        in `refresh`, both off the control path)."""
        self.delay.add(t, command_sent, measured, speed, measured_age_s)
        self.fit.add(prediction_then, target_now)
        self._last_t = t

    def refresh_due(self) -> bool:
        """True once per compute_every_s of grid time (the lockstep loop refreshes in line on it)."""
        if self._last_t >= self._next_refresh:
            self._next_refresh = self._last_t + self.compute_every_s
            return True
        return False

    def snapshot(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of both windows (take under the loop's lock; compute outside it)."""
        return self.delay.snapshot(), self.fit.snapshot()

    def refresh(self, snapshot: tuple[np.ndarray, np.ndarray]) -> None:
        """The numpy work and the verdict. Safe to run beside tick(): it reads only the snapshot."""
        self.delay.compute(snapshot[0])
        self.fit.compute(snapshot[1])
        self.refreshes += 1
        self.reason = self.verdict()

    def verdict(self) -> str:
        """The pass-through reason the estimates give now ("" when none)."""
        delay = self.delay.estimate
        if (self.model_tau_s is not None and delay.delay_s == delay.delay_s    # an accepted delay exists
                and abs(delay.delay_s - self.model_tau_s) > self.settings.delay_tolerance_s):
            return DELAY_MISMATCH
        ce = self.fit.estimate.ce
        if ce == ce and ce < self.settings.min_ce:
            return FIT_LOW
        return ""

    def status(self) -> dict[str, Any]:
        """For the 1 Hz status (`online`): estimates, verdict, tolerances. JSON-ready (NaN → None)."""
        d = self.delay.estimate
        f = self.fit.estimate
        mismatch = (d.delay_s - self.model_tau_s) if self.model_tau_s is not None and d.delay_s == d.delay_s \
            else math.nan
        return _finite({
            "delay_s": d.delay_s, "delay_confidence": d.confidence, "delay_accepted": d.accepted,
            "delay_excited_s": d.excited_s, "model_tau_s": self.model_tau_s, "delay_mismatch_s": mismatch,
            "delay_tolerance_s": self.settings.delay_tolerance_s,
            "cc": f.cc, "ce": f.ce, "fit_samples_s": f.samples_s, "fit_target_std_rad": f.target_std_rad,
            "min_ce": self.settings.min_ce, "reason": self.reason,
        })

    def to_state(self) -> dict[str, Any]:
        """What survives a restart: the accepted delay and the last fit (not the raw windows)."""
        d = self.delay.estimate
        f = self.fit.estimate
        return _finite({"delay_s": d.delay_s, "delay_confidence": d.confidence, "cc": f.cc, "ce": f.ce, "fit_samples_s": f.samples_s,
                        "fit_target_std_rad": f.target_std_rad})

    def from_state(self, state: dict[str, Any]) -> None:
        """Restore a previous drive's estimates (the state file is keyed by model and vehicle)."""
        def num(key: str) -> float:
            value = state.get(key)
            return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) \
                and math.isfinite(value) else math.nan
        confidence = num("delay_confidence")
        samples_s = num("fit_samples_s")
        self.delay.restore(num("delay_s"), confidence if confidence == confidence else 0.0)
        self.fit.estimate = FitEstimate(num("cc"), num("ce"), samples_s if samples_s == samples_s else 0.0,
                                        num("fit_target_std_rad"))
        self.reason = self.verdict()


def _finite(record: dict[str, Any]) -> dict[str, Any]:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in record.items()}
