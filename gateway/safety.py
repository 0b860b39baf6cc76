"""The safety gate: the learned correction u1 is only ever a bounded, checked addition to u2.

Three layers, each a small class, combined by `SafetyGate` (used by `dbw_gateway.core.GatewayCore`):

1. `InputRangeCheck`: the model is valid only on inputs like those it was trained on (the
   metadata's per-feature input_min/max, widened by INPUT_RANGE_MARGIN of the span).
2. `PredictionCheck` + `ResidualMonitor`: ê must be finite and plausible, and the prediction made
   τ ago must match the error realised now (running RMS over a window), else `residual_high`.
3. `OutputLimiter`: whatever the model says, u1 is bounded in size and rate, the rate also by the
   lateral jerk it may add, and u = u2 + u1 may not exceed the |u| cap or the lateral-acceleration
   limit (kinematic bicycle model) beyond what the planner's own u2 asks. A correction is cut back to
   those limits; one that cutting back reduces to nothing is dropped (pass-through, reason `safety`).

Invariants (tested with hypothesis in tests/test_safety.py): |u − u2| ≤ max_correction; |u1| changes
by at most max_correction_rate × (time since the last command, at most T) from the last applied u1
(0 after a pass-through, so a correction always ramps in): a limit per second of real time whatever
the command rate, except that the output check may cut it back further towards 0;
|u| ≤ max(cap, |u2|); |a_lat(u)| ≤ max(limit, |a_lat(u2)|); u is finite;
in pass-through u is u2 itself. The gate never makes a command: it is only called with a planner's u2.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from .model_meta import ModelMetadata

# ---------------------------------------------------------------------------------- named limits

# Features may exceed the training range by this fraction of its span. A tanh MLP extrapolates badly
# (its hidden units saturate) outside the data it saw; 10 % absorbs sensor noise and quantisation at
# the edges of the training set without letting the car drive far outside it.
INPUT_RANGE_MARGIN = 0.10

# |ê| above this is not a steering error the plant can produce: the ECU tracks at a few hundred deg/s
# (Dataspeed SVEL up to 500 deg/s), so over the 0.2 s delay plus its lag an error reaches about
# 400 deg/s × 0.2 s ≈ 80 deg of steering wheel. A larger prediction is a broken model or bad input.
MAX_PLAUSIBLE_E_HAT_RAD = math.radians(90.0)

# Residual check: the prediction made τ ago for now vs the error realised now, RMS over 1 s
# (20 cycles at T = 0.05 s), judged once half the window is filled.
RESIDUAL_WINDOW = 20
RESIDUAL_MIN_SAMPLES = 10
# 0.15 rad (8.6 deg of steering wheel) RMS: about twice the residual of a model with CE ≈ 0.9 on the
# paper's plant (error RMS 0.254 rad, paper Fig. 6); above it the model explains less than half the
# error and its correction can destabilise the loop (a quick loop model oscillated from kp ≥ 0.7).
RESIDUAL_RMS_LIMIT_RAD = 0.15
# ... and only when the residual is also above this multiple of the RMS of the error the model
# predicts (the error without compensation, y). With u1 = kp·ê (0 < kp ≤ 1) the error left is about
# (1 − kp)·y + kp·(y − ê), so while |y − ê| < |y| the correction leaves a smaller error than no
# correction at all; at a residual as large as the error itself it starts to make it larger. In the
# closed-loop double lane change an absolute-only limit cut compensation in and out during every
# turn, and those drop-outs cost more than the model's misses (max lateral error 0.29 m against
# 0.14 m, see docs/ARCHITECTURE.md "Core API"); with this criterion only a model that is worse than
# no model is dropped.
RESIDUAL_RELATIVE_LIMIT = 1.0
# Hysteresis: after `residual_high` the model is trusted again only once the RMS is below this
# fraction of the limit, so the gate does not chatter between compensation and pass-through.
RESIDUAL_RECOVER_FRACTION = 0.7
# The correction sent at t − τ has reached the measured angle by t (unit-gain actuator after its
# delay), so the error expected now is ê − ACTUATOR_GAIN·u1 of that cycle.
ACTUATOR_GAIN = 1.0

# Lateral jerk the correction alone may add (m/s³), through the bicycle model: ISO 11270's limit for
# lane keeping, 5 m/s³ (openpilot's 3.6 m/s³ is its own, tighter value with a bank-angle tolerance;
# Autoware's vehicle_cmd_gate allows 7 m/s³). A correction is a small addition, never a manoeuvre of
# its own, so it alone gets the whole budget only at the limit. It tightens the rate limit with
# speed: 5·L·ratio/v² rad/s.
MAX_CORRECTION_LAT_JERK_M_S3 = 5.0

# The speed report lags and is quantised; the lateral limits assume the car is this much faster than
# reported, so they are never looser than the physics (and stay finite at standstill).
SPEED_MARGIN_M_S = 1.0

# Relative float rounding of a time difference (k·T − (k−1)·T vs T), far below any real jitter.
_TIME_ROUNDING = 1e-9

# Road-wheel angles are kept below this in tan()/cos() so the bicycle model stays finite.
_MAX_ROAD_ANGLE_RAD = 0.49 * math.pi


@dataclass(frozen=True)
class SafetyLimits:
    """Configured bounds, SI (the same field names as dbw_gateway.config.LimitsConfig)."""

    max_correction_rad: float          # |u1|
    max_correction_rate_rad_s: float   # |du1/dt|
    max_command_rad: float             # |u| cap
    max_lateral_accel_m_s2: float      # bicycle-model lateral acceleration the correction may not exceed
    staleness_s: float                 # reports older than this: pass-through

    def __post_init__(self) -> None:
        for name in ("max_correction_rad", "max_correction_rate_rad_s", "max_command_rad",
                     "max_lateral_accel_m_s2", "staleness_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"SafetyLimits.{name} must be finite and > 0, got {value}")


# ------------------------------------------------------------------------------- model validity


class InputRangeCheck:
    """Is a feature sample inside the training range (plus margin)?"""

    def __init__(self, input_min: Sequence[float], input_max: Sequence[float],
                 margin: float = INPUT_RANGE_MARGIN):
        if len(input_min) != len(input_max):
            raise ValueError("input_min and input_max differ in length")
        self.low: list[float] = []
        self.high: list[float] = []
        for lo, hi in zip(input_min, input_max, strict=True):
            span = max(hi - lo, 0.0)
            self.low.append(lo - margin * span)
            self.high.append(hi + margin * span)

    def inside(self, sample: Sequence[float]) -> bool:
        """True when every value is inside its widened range (NaN is never inside)."""
        low, high = self.low, self.high
        for i, value in enumerate(sample):  # noqa: SIM110 - a plain loop, no generator, on the hot path
            if not (low[i] <= value <= high[i]):
                return False
        return True


def check_prediction(e_hat: float, max_abs: float = MAX_PLAUSIBLE_E_HAT_RAD) -> str | None:
    """None if ê is usable, else the pass-through reason."""
    if not math.isfinite(e_hat):
        return "non_finite"
    if abs(e_hat) > max_abs:
        return "implausible"
    return None


class ResidualMonitor:
    """Is the model still predicting the error it is compensating? Running RMS over a window.

    At each model-grid cycle the error realised now, e = u2 − θ, is compared with what the prediction
    made τ ago (true time, within T/2) expects: ê − u1 (the correction u1 sent then has reached θ by now, ACTUATOR_GAIN). The model's own
    target, the error without compensation, is estimated as y = e + u1 of that cycle. The model is
    judged bad (`high`) when the residual RMS is above `limit_rad` AND above `relative_limit` × the RMS
    of y: large absolute misses during a large manoeuvre are tolerated as long as the correction still
    reduces the error (residual below the error itself); small errors are never judged. It recovers when either RMS ratio falls below `recover_fraction` of its limit.
    """

    def __init__(self, period_s: float, tau_s: float, limit_rad: float = RESIDUAL_RMS_LIMIT_RAD,
                 window: int = RESIDUAL_WINDOW, min_samples: int = RESIDUAL_MIN_SAMPLES,
                 recover_fraction: float = RESIDUAL_RECOVER_FRACTION,
                 relative_limit: float = RESIDUAL_RELATIVE_LIMIT):
        self.period_s = period_s
        self.tau_s = tau_s
        self.limit_rad = limit_rad
        self.relative_limit = relative_limit
        self.recover_fraction = recover_fraction
        self.window = window
        self.min_samples = min_samples
        self.delay_cycles = max(0, math.floor(tau_s / period_s + 0.5))
        # Predictions are kept by grid slot round(t/T) (true time, not a count of calls), so a cycle
        # that was skipped or a planner slower than T still finds the prediction made τ ago.
        slots = self.delay_cycles + 2
        self._slots = slots
        self._inv_period = 1.0 / period_s
        self._pred_t = [math.nan] * slots
        self._pred_e = [math.nan] * slots     # ê made at that cycle
        self._pred_u1 = [0.0] * slots         # u1 applied at that cycle
        self._r2 = [0.0] * window
        self._y2 = [0.0] * window
        self.reset()

    def reset(self) -> None:
        """Forget predictions and residuals (new model)."""
        for i in range(len(self._pred_t)):
            self._pred_t[i] = math.nan
            self._pred_e[i] = math.nan
            self._pred_u1[i] = 0.0
        for i in range(self.window):
            self._r2[i] = 0.0
            self._y2[i] = 0.0
        self._anchor = math.nan         # s, time of the first record: slots are counted from it
        self._n = 0
        self._next = 0
        self._sum_r2 = 0.0
        self._sum_y2 = 0.0
        self.high = False
        # The last pair observe() matched (NaN when none): ê made τ ago and the error it should have
        # predicted, y. The online fit monitor (gateway/online.py) scores these pairs.
        self.matched_prediction = math.nan
        self.matched_target = math.nan
        self.rms = math.nan            # residual RMS over the window, rad
        self.target_rms = math.nan     # RMS of the estimated uncompensated error y, rad

    def observe(self, error_now: float, now: float) -> None:
        """Start of a cycle: compare the realised error u2 − θ with the prediction made τ ago."""
        self.matched_prediction = self.matched_target = math.nan
        then = now - self.tau_s
        offset = then - self._anchor            # NaN before the first record
        if not (math.isfinite(error_now) and math.isfinite(offset)):
            return
        slot = math.floor(offset * self._inv_period + 0.5) % self._slots
        if not abs(then - self._pred_t[slot]) <= 0.5 * self.period_s:
            return
        correction = ACTUATOR_GAIN * self._pred_u1[slot]
        r = error_now - (self._pred_e[slot] - correction)
        y = error_now + correction
        self.matched_prediction = self._pred_e[slot]
        self.matched_target = y
        i = self._next
        self._sum_r2 += r * r - self._r2[i]
        self._sum_y2 += y * y - self._y2[i]
        self._r2[i] = r * r
        self._y2[i] = y * y
        i += 1
        if i == self.window:
            i = 0
            self._sum_r2 = math.fsum(self._r2)    # once per window: no drift of the running sums
            self._sum_y2 = math.fsum(self._y2)
        self._next = i
        if self._n < self.window:
            self._n += 1
        self.rms = math.sqrt(max(self._sum_r2, 0.0) / self._n)
        self.target_rms = math.sqrt(max(self._sum_y2, 0.0) / self._n)
        if self._n >= self.min_samples:
            relative = self.relative_limit * self.target_rms
            if self.rms > self.limit_rad and self.rms > relative:
                self.high = True
            elif self.rms < self.recover_fraction * self.limit_rad or \
                    self.rms < self.recover_fraction * relative:
                self.high = False

    def take_match(self) -> tuple[float, float]:
        """(ê made τ ago, the error it should have predicted) matched this cycle, then forgotten."""
        pair = (self.matched_prediction, self.matched_target)
        self.matched_prediction = self.matched_target = math.nan
        return pair

    def record(self, e_hat: float, u1: float, now: float) -> None:
        """End of a cycle: the prediction (NaN if none) and the correction actually applied."""
        if not math.isfinite(now):
            return
        if self._anchor != self._anchor:         # NaN: the first record sets the grid's phase
            self._anchor = now
        slot = math.floor((now - self._anchor) * self._inv_period + 0.5) % self._slots
        if math.isfinite(e_hat):
            self._pred_t[slot] = now
            self._pred_e[slot] = e_hat
            self._pred_u1[slot] = u1
        else:
            self._pred_t[slot] = math.nan


# ------------------------------------------------------------------------------- output limits


class OutputLimiter:
    """Bounds the correction whatever the model says. Stateful in the last applied u1 and its time.

    Rate limits are per second of real time: a command may move u1 by at most rate × the time since
    the last command this limiter answered (applied or passed through), so a burst of commands 1 ms
    apart moves u1 no faster than commands T apart. A gap longer than `period_s` earns no more than one
    period's step (after a gap the correction resumes no faster than in continuous running), and a
    command at the same or an earlier time than the last one may not move u1 at all.
    """

    def __init__(self, limits: SafetyLimits, *, period_s: float, wheelbase_m: float, steer_ratio: float,
                 max_lateral_jerk_m_s3: float = MAX_CORRECTION_LAT_JERK_M_S3,
                 speed_margin_m_s: float = SPEED_MARGIN_M_S):
        if not (wheelbase_m > 0 and steer_ratio > 0 and period_s > 0):
            raise ValueError("wheelbase_m, steer_ratio and period_s must be > 0")
        self.limits = limits
        self.period_s = period_s
        # Commands k·T apart on a sender's clock differ from T by float rounding: they get one period.
        self._period_floor = period_s * (1.0 - _TIME_ROUNDING)
        self.wheelbase_m = wheelbase_m
        self.steer_ratio = steer_ratio
        self.max_lateral_jerk_m_s3 = max_lateral_jerk_m_s3
        self.speed_margin_m_s = speed_margin_m_s
        self.u1_prev = 0.0          # the correction applied at the last command (0 after pass-through)
        self.t_prev = -math.inf     # s, time of the last command answered (-inf: none yet)
        self.counters = {"limited_size": 0, "limited_rate": 0, "limited_output": 0}

    def reset(self, now: float = -math.inf) -> None:
        """A pass-through at `now`: u1 was 0 then, so the next correction ramps in from zero."""
        self.u1_prev = 0.0
        self.t_prev = now

    def bounds(self, u2: float, speed: float) -> tuple[float, float]:
        """(largest |u| allowed in rad, largest |du1/dt| in rad/s) for this u2 at this speed (m/s).

        |u|: the cap and the lateral-acceleration limit (bicycle model), never less than the
        planner's own |u2|. |du1/dt|: the configured rate, tightened by the lateral jerk the
        correction may add at the largest allowed |u|:
        da/dt = v²/(L·ratio)·sec²(δ)·du/dt  →  du/dt ≤ j·L·ratio·cos²(δ)/v².
        """
        v = abs(speed) + self.speed_margin_m_s
        v2 = v * v
        ratio = self.steer_ratio
        limits = self.limits
        lateral = ratio * math.atan(limits.max_lateral_accel_m_s2 * self.wheelbase_m / v2)
        magnitude = max(min(limits.max_command_rad, lateral), abs(u2))
        c = math.cos(min(magnitude / ratio, _MAX_ROAD_ANGLE_RAD))
        jerk_rate = self.max_lateral_jerk_m_s3 * self.wheelbase_m * ratio * c * c / v2
        return magnitude, min(limits.max_correction_rate_rad_s, jerk_rate)

    def apply(self, u2: float, u1: float, speed: float, now: float) -> tuple[float, float, str | None]:
        """(u, u1 applied, None) or (u2, 0.0, "safety") when nothing of the correction may pass.

        `now` (s, monotonic) is when the command was received: the rate step is rate × the time since
        the last command, at most `period_s`.
        """
        elapsed = now - self.t_prev
        self.t_prev = now
        if not (math.isfinite(u2) and math.isfinite(u1) and math.isfinite(speed)):
            self.u1_prev = 0.0
            return u2, 0.0, "safety"
        if not elapsed > 0.0:                   # same time, time went backwards, or NaN: no step
            elapsed = 0.0
        elif elapsed > self._period_floor:      # one period (within float rounding of k·T) or more
            elapsed = self.period_s
        bound = self.limits.max_correction_rad
        if u1 > bound or u1 < -bound:
            self.counters["limited_size"] += 1
            u1 = bound if u1 > 0 else -bound
        magnitude, rate = self.bounds(u2, speed)
        step = rate * elapsed
        prev = self.u1_prev
        low, high = prev - step, prev + step
        if u1 > high or u1 < low:
            self.counters["limited_rate"] += 1
            u1 = high if u1 > high else low     # between u1 and u1_prev, so still within ±bound
        u = u2 + u1
        if u > magnitude or u < -magnitude:
            self.counters["limited_output"] += 1
            u = magnitude if u > 0 else -magnitude
            u1 = u - u2                          # moved towards 0: |u1| only shrinks
            if u1 == 0.0:
                self.u1_prev = 0.0
                return u2, 0.0, "safety"
        self.u1_prev = u1
        return u, u1, None


# ------------------------------------------------------------------------------------- the gate


class SafetyGate:
    """Model validity (inputs, prediction, residual) and the output limiter, for one model."""

    def __init__(self, limits: SafetyLimits, *, period_s: float, wheelbase_m: float, steer_ratio: float,
                 metadata: ModelMetadata | None = None,
                 max_e_hat_rad: float = MAX_PLAUSIBLE_E_HAT_RAD,
                 residual_limit_rad: float = RESIDUAL_RMS_LIMIT_RAD):
        self.limits = limits
        self.max_e_hat_rad = max_e_hat_rad
        self.output = OutputLimiter(limits, period_s=period_s, wheelbase_m=wheelbase_m,
                                    steer_ratio=steer_ratio)
        self.inputs = InputRangeCheck(metadata.input_min, metadata.input_max) if metadata else None
        self.residual = ResidualMonitor(period_s, metadata.tau_s, residual_limit_rad) if metadata else None

    def features_inside(self, sample: Sequence[float]) -> bool:
        return self.inputs is not None and self.inputs.inside(sample)

    def check_prediction(self, e_hat: float) -> str | None:
        return check_prediction(e_hat, self.max_e_hat_rad)

    def apply(self, u2: float, u1: float, speed: float, now: float) -> tuple[float, float, str | None]:
        return self.output.apply(u2, u1, speed, now)

    def passthrough(self, now: float = -math.inf) -> None:
        """The command at `now` passed u2 through: the next correction starts from zero."""
        self.output.reset(now)

    def reset(self) -> None:
        self.output.reset()
        if self.residual is not None:
            self.residual.reset()
