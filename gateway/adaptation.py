"""Closed-loop gain adaptation: how much of the correction u1 this car and planner should get.

Why: removing the actuator delay helps a planner the delay makes oscillate and hurts one that was
tuned around it (a long look-ahead that cuts corners once the wheel is no longer late). A fixed gain
cannot be right for both, so the applied share g ∈ [0, 1] of u1 (on top of kp, ki, kd and the gain
schedule) starts at 0 on a new car or a new model and is set from what the gateway observes, over
windows of `window_s` seconds of *eligible* driving (the model runs, no other pass-through reason,
the gain schedule lets a correction through, speed at least `MIN_SPEED_M_S`).

**With the planner's own lateral error** (optional role `planner_lateral_error`): the objective.
Comparing the error of one stretch of road with another's is hopeless (it varies 2–3× between 20 s
windows of one drive at one g, measured), so the adapter asks, within each window, *how much of the
planner's error the lateral displacement of the delay (or of the correction) explains*:

- y_f: the planner's lateral error, its part faster than `HIGHPASS_S` (the steady offset in a long
  bend is the look-ahead's geometry, which g does not change);
- y_d: the lateral displacement the late wheel caused over the planner's reaction time: the steering
  error e = u2 − θ as road-wheel angle, times v²/L (kinematic lateral acceleration), integrated twice
  with leak `REACTION_S` (the planner corrects what is older), high-passed like y_f;
- y_c: the same for the correction the car received, u1 delayed by the actuator's τ.

At g = 0 the least-squares share of y_d to remove from y_f is R = Σ y_f·y_d / Σ y_d²; removing a
share s of the delay's effect minimises the error at s = R, so g* = R. At g > 0 the correction's
own displacement says whether more or less of it would help: the error without it is y_f − y_c, and
the best multiple of it is 1 − Σ y_f·y_c / Σ y_c², so g* = g·(1 − Σ y_f·y_c / Σ y_c²). Both are
pooled over windows weighted by their excitation (Σ y²). g rises towards g* by at most `step` per
window ("slowly"); it falls to g* at once ("fast") when g* < g/2, where the correction adds more
error than it removes, and by at most `FALL_STEP` a window while g/2 ≤ g* < g, where it still helps. On the simulator's DLC the estimate reproduces
the measured optimum: R ≈ 1.0 for the lightly damped planner (k = 0.3 s), ≈ 0.65 at k = 0.45 s
and ≤ 0 at k = 0.6 s, where compensation makes corner cutting worse (docs/adaptation.md).

**Without it**: what the gateway sees of harm is not enough to judge help (corner cutting makes u2
*smoother* while the path error grows), so the adapter stays out (g = 0, reason `calm`) unless the
baseline at g = 0 shows a delay-made oscillation: the planner's command swinging at least
`osc_try_per_min` times a minute (extrema with `SWING_HYSTERESIS_RAD`). Then g rises by `step`
per window up to 1, and falls back to 0 if, pooled over `CONFIRM_WINDOWS` windows at g ≥ `JUDGE_GAIN`
(and over every such window after them), the swings rose by `OSC_HARM_SHARE` or the command's RMS
rate by `RATE_HARM_SHARE` (one window at g ≥ 0.5 with twice the baseline's rate ends it at once;
the stability guard catches a loop that oscillates within seconds). Whether the correction *helps*
is not judged without the lateral error: measured, the swing count of stretches of road minutes apart
(or of interleaved 5 s blocks at g = 0 and 1) differs more by road than by g, so a "the oscillation
went away" rule sent g to 1 or 0 by where the windows fell. What is judged is the try (a baseline
that oscillates, pooled over a minute) and harm (pooled over 90 s at full gain).

**Either way, a correction the model's own checks keep cutting is not given**: where the model's
per-cycle checks (`MODEL_CHECK_REASONS`: its inputs outside the training range, a high residual, ...)
take a live correction away more than `CUT_MAX_PER_MIN` times a minute of eligible driving (pooled,
at least `CUT_MIN_COUNT` cuts), g is 0 (reason `intermittent`). Each cut drops u1 to 0 at once (the
pass-through is exact) just as the manoeuvre leaves the model's range, and the rest of it is driven
uncompensated from a state the correction shaped: on the hydraulic actuator at τ = 0.1 s (MKZ, 100 Hz,
pure pursuit 0.35, tuning seeds 101-103) the full correction made the DLC's max error 5.6-9.2 % worse
although, with the range check lifted, the same correction makes it 41 % better (seed 101). Neither
rule above can see this: they judge only the eligible cycles, which are the ones the model is in range.
The rate does not depend on g (the cut is counted on the correction before g), so it is known before
any correction is applied: the paper's plant is cut 0.5 times a minute, that hydraulic plant 14-19.

The stability guard (gateway/guard.py) latching `unstable` cuts g by `UNSTABLE_BACKOFF` at once.

Pure class, O(1) per model-grid cycle, no I/O. `state()` and `restore()` give and take the JSON-ready
section `adaptation` of the state file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .guard import GAP_S, UNSTABLE, StabilityGuard, SwingTracker

# ---- what is measured ----------------------------------------------------------------------------------
# Swing hysteresis of u2 (steering-wheel angle): above the planner's reaction to the ECU's
# disturbance (≈ 1–2° of u2 on a straight), below the 10–40° swings of a delay-made oscillation.
SWING_HYSTERESIS_RAD = math.radians(5.0)
# Below this speed the loop is parking, not tracking: no evidence either way.
MIN_SPEED_M_S = 3.0
# Leak of the double integration of the lateral acceleration: about the time a path-tracking planner
# takes to take back a lateral displacement (pure pursuit's look-ahead time ld/v is 0.3–0.7 s).
REACTION_S = 0.5
# High-pass of y_f, y_d, y_c: the delay's share of the lateral error swings at 0.3–1 Hz.
HIGHPASS_S = 1.0
# A window's lateral figures count when the role was fresh in at least this share of its cycles.
LAT_COVERAGE = 0.8
# |planner lateral error| above this is not tracking but a fault or another path: not used (m).
LAT_ERROR_MAX_M = 5.0
# Excitation a window needs to carry weight: RMS of y_d (or y_c) of 3 mm (the DLC at 30 km/h gives
# 40–75 mm, a calm straight < 1 mm).
EXCITATION_MIN_M = 0.003

# Actuator delay assumed for the correction's displacement when no model says (the paper's τ).
DEFAULT_TAU_S = 0.2

# ---- the rules -------------------------------------------------------------------------------------------
POOL_DECAY = 0.5               # weight of the older windows in the pooled estimate, per window
# Without lateral error every judgement is pooled over several windows: on the warm-up road the u2
# swing count of ONE 15 s window ranges 4-44 a minute at one g (measured, MKZ, k = 0.35 s, seeds 1-2),
# while the delay's share of it that the correction removes is 20-40 %. Judged on one window, g went
# to 1 or to 0 by where the window fell on the road (evaluation seeds: g 0.40 on average). Pooled over
# the whole 130 s warm-up the swings separate (tuning seeds 101-103): k = 0.30/0.35 s 30-37 a minute
# at g = 0, 18-24 at g = 1 (−22…−42 %); k = 0.45 s 21-23 at g = 0; k = 0.6 s 13-16.
BASELINE_WINDOWS = 4           # without lateral error: windows at g = 0 before deciding (pooled, 60 s)
JUDGE_GAIN = 0.75              # ... the correction is judged on windows at g ≥ this (the full step)
CONFIRM_WINDOWS = 6            # ... pooled over this many of them before the first judgement
OSC_HARM_SHARE = 0.10          # ... where the swings may not be more than 10 % above the baseline (pooled)
RATE_HARM_SHARE = 0.25         # ... and the command's RMS rate not 25 % above it (over-correction: 1.2–15×)
RATE_HARM_AT_ONCE = 1.0        # any one window at g ≥ 0.5 with the command's RMS rate 2× the baseline: g to 0 at once
UNSTABLE_BACKOFF = 0.25        # the guard latched: g to a quarter
G_MIN = 0.05                   # below this g is 0 (a 5 % share corrects nothing measurable)
# With the lateral error: g leaves 0 only when the pooled estimate g* reaches G_START, and falls back
# to 0 below G_STOP (hysteresis). The most a correction at g* can remove is S·g*² of the error
# (J(g) below): a quarter of S at g* = 0.5, a tenth at 0.3. At g* ≈ 0.3 (pure pursuit at its own
# best k = 0.5 s, 50 Hz, the delay actuator: pooled g* 0.25-0.51 after the warm-up on every car)
# that tenth is smaller than how one manoeuvre's peak error scatters from seed to seed: the DLC's
# max error there moved by +3…+7 % on tuning seed 101, +4.7…+12.5 % on evaluation seed 1 and
# −6.9…+1.5 % on validation seed 201 (one case worse: Escort, −6.9 %), at the same g. So g enters
# only where the delay explains at least half of the fast error. Earlier, 0.3 was chosen so that
# k = 0.6 s (g* ≈ 0.1) and τ = 0.1 s under a τ = 0.2 s model (g* ≈ 0.2, max error 2–5 % worse on
# the tuning seeds) stay out; both still do.
G_START = 0.5
G_STOP = 0.3
# With the lateral error, g above the pooled g*: the error at g is J(g) = J(0) + S·(g² − 2·g·g*)
# (S = Σ y_c² of the full correction), so the correction still removes more error than it adds while
# g* > g/2. Below that g falls to g* at once; above it g comes down by at most FALL_STEP a window.
# Why not at once: at g = 1 on the paper's plant (warm-up road, tuning seeds 101-103, MKZ and Escort)
# the pooled g* dips to 0.72-0.92 in single windows and is back above 1 in the next one, so falling
# to the dip took up to a quarter of a correction that helps; and the loss of being above a true g*
# in (g/2, g), (g − g*)²·S, is small against what the correction still gives, (2·g·g* − g²)·S.
HARM_SHARE = 0.5
FALL_STEP = 0.125
RETRY_WINDOWS = 8              # without lateral error, after harm: windows before trying again
# Cuts of a live correction by the model's own per-cycle checks (the core's reasons of that name): more
# than CUT_MAX_PER_MIN a minute of eligible driving (pooled over the drive, at least CUT_MIN_COUNT of
# them) and g is 0. Measured on the warm-up road at g = 1, tuning seed 101: the paper's plant (MKZ,
# delay actuator, 20 Hz, τ 0.2 s) 2 cuts in 4.3 min (0.5/min); MKZ and Escort on the hydraulic actuator,
# 100 Hz, τ 0.1 s: 57 cuts in 3.0 and 3.2 min (19 and 18/min), u1 3.9-4.9° at the cut (7-8° in the DLC).
MODEL_CHECK_REASONS = frozenset(("out_of_range", "residual_high", "implausible", "non_finite"))
CUT_MAX_PER_MIN = 5.0
CUT_MIN_COUNT = 3

# Objectives and phases (telemetry `g_reason` says which and why).
LATERAL = "lateral"            # the planner's lateral error is the objective
OSCILLATION = "oscillation"    # no lateral error: the baseline oscillates, the correction must remove it
CALM = "calm"                  # no lateral error, no oscillation: stays out (inactive)
INTERMITTENT = "intermittent"  # the model's checks keep cutting the correction: g = 0 (either objective)
BASELINE = "baseline"          # first window(s) at g = 0
OFF = "off"                    # adaptation disabled: g fixed


@dataclass(frozen=True)
class AdaptationSettings:
    """The adaptation's configurable part (config section `adaptation:`)."""

    enabled: bool = True
    initial_gain: float = 0.0          # g on a new car or model (not enabled: g = 1, today's behaviour)
    step: float = 0.5                  # most g rises per window
    window_s: float = 15.0             # eligible driving per window
    osc_try_per_min: float = 25.0      # baseline oscillation that is a reason to try (u2 swings/min)

    def __post_init__(self) -> None:
        if not (0.0 <= self.initial_gain <= 1.0):
            raise ValueError(f"adaptation.initial_gain must be in [0, 1], got {self.initial_gain}")
        if not (0.0 < self.step <= 1.0):
            raise ValueError(f"adaptation.step must be in (0, 1], got {self.step}")
        for name in ("window_s", "osc_try_per_min"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"adaptation.{name} must be > 0, got {value}")


class _Window:
    """Running sums of one window."""

    __slots__ = ("duration", "n", "rate_sq", "swings", "lat_n", "g_sum", "shadow_n", "cuts",
                 "s_dd", "s_fd", "s_cc", "s_fc")

    def __init__(self) -> None:
        self.clear()

    def clear(self) -> None:
        self.duration = 0.0
        self.n = 0
        self.rate_sq = 0.0
        self.swings = 0
        self.lat_n = 0
        self.g_sum = 0.0
        self.shadow_n = 0                 # cycles in shadow mode (g = 0 evidence)
        self.cuts = 0                     # live correction taken away by the model's checks
        self.s_dd = self.s_fd = self.s_cc = self.s_fc = 0.0


def _r(x: float) -> float | None:
    return None if x != x else round(float(x), 5)


class GainAdaptation:
    """The gain g (`gain`) and why (`reason`), adapted once per model-grid cycle by `update`."""

    def __init__(self, settings: AdaptationSettings | None = None, *, wheelbase_m: float = 2.85,
                 steer_ratio: float = 14.8, tau_s: float = DEFAULT_TAU_S, period_s: float = 0.05):
        self.settings = settings or AdaptationSettings()
        s = self.settings
        self.gain = s.initial_gain if s.enabled else 1.0     # disabled: today's full correction
        self.phase = BASELINE if s.enabled else OFF
        self.reason = self.phase
        self._k_lat = 1.0 / (wheelbase_m * steer_ratio)   # a_y = v² · sw_angle / (L · ratio)
        self._delay = [0.0] * max(1, round(tau_s / period_s))
        self._delay_i = 0
        # Oscillation baseline at g = 0 (no lateral error).
        self.baseline: dict[str, float] = {"duration_s": 0.0, "osc_per_min": math.nan, "u2_rate_rms": math.nan}
        # Pooled lateral estimate: Σ weight·g*, Σ weight (decayed per window).
        self._pool_wg = 0.0
        self._pool_w = 0.0
        self.g_star = math.nan
        self.windows = 0
        self.harms = 0
        self.last_window: dict[str, Any] | None = None
        # Pooled swing counts and command rates at g = 0 (baseline) and at g ≥ 0.5 (confirmation).
        self._base_swings = self._base_n = self._base_windows = 0
        self._base_rate_sq = 0.0
        self._confirm = self._on_swings = self._on_n = 0
        self._on_rate_sq = self._on_time = 0.0
        self._wait = 0
        # Cuts of the live correction by the model's checks, pooled over the drive: count, eligible s.
        self._cut_n = 0
        self._cut_time = 0.0
        self._live = False                # the last cycle was eligible (a correction was live)
        self._w = _Window()
        self._swings = SwingTracker(SWING_HYSTERESIS_RAD)
        self._restart_signals()

    def _restart_signals(self) -> None:
        self._live = False
        self._t = math.nan
        self._u2 = math.nan
        self._swings.reset()
        # double integrators (velocity, displacement) of the delay's and the correction's a_y; low-passes
        self._vd = self._yd = self._vc = self._yc = 0.0
        self._lp_f = self._lp_d = self._lp_c = math.nan
        for i in range(len(self._delay)):
            self._delay[i] = 0.0

    # ------------------------------------------------------------------------------------ per cycle

    def update(self, t: float, u2: float, error: float, u1_applied: float, speed: float,
               lateral_error: float, eligible: bool, shadow: bool = False, model_check: bool = False) -> float:
        """One model-grid cycle. `error` = u2 − θ; `eligible`: the loop ran normally, correction scheduled in.

        `shadow`: the correction was computed but not applied (mode shadow): the cycle is g = 0
        evidence whatever g is, and only the lateral estimate may move g (it needs no applied u1).
        `model_check`: one of the model's own checks (MODEL_CHECK_REASONS) held the correction back;
        right after an eligible cycle that is a cut of the live correction.
        """
        if self.phase == OFF:
            return self.gain
        dt = t - self._t
        if not (dt > 0.0) or dt > GAP_S or not math.isfinite(u2):
            self._restart_signals()
            self._t = t
            self._u2 = u2
            return self.gain
        rate = (u2 - self._u2) / dt
        self._t = t
        self._u2 = u2
        # u1 as the wheel receives it, τ later.
        delay = self._delay
        i = self._delay_i
        u1_late = delay[i]
        delay[i] = u1_applied
        self._delay_i = (i + 1) % len(delay)
        if not eligible or not speed >= MIN_SPEED_M_S or error != error:
            if model_check and self._live and speed >= MIN_SPEED_M_S:
                self._w.cuts += 1
            self._live = False
            return self.gain
        self._live = True
        w = self._w
        w.duration += dt
        w.n += 1
        if shadow:
            w.shadow_n += 1
        else:
            w.g_sum += self.gain
        w.rate_sq += rate * rate
        if self._swings.update(t, u2) is not None:
            w.swings += 1
        if lateral_error == lateral_error and abs(lateral_error) <= LAT_ERROR_MAX_M:
            self._lateral(dt, speed, error, u1_late, lateral_error, w)
        if w.duration >= self.settings.window_s:
            self._close_window()
        return self.gain

    def _lateral(self, dt: float, speed: float, error: float, u1_late: float, lat: float, w: _Window) -> None:
        """Advance y_d, y_c and the high-passes by dt; add the window's products."""
        k = speed * speed * self._k_lat
        leak = dt / REACTION_S
        self._vd += (-k * error - self._vd / REACTION_S) * dt
        self._yd += self._vd * dt - self._yd * leak
        self._vc += (k * u1_late - self._vc / REACTION_S) * dt
        self._yc += self._vc * dt - self._yc * leak
        a = min(1.0, dt / HIGHPASS_S)
        lp_f = self._lp_f
        if lp_f != lp_f:
            self._lp_f, self._lp_d, self._lp_c = lat, self._yd, self._yc
            return
        lp_f += (lat - lp_f) * a
        lp_d = self._lp_d + (self._yd - self._lp_d) * a
        lp_c = self._lp_c + (self._yc - self._lp_c) * a
        self._lp_f, self._lp_d, self._lp_c = lp_f, lp_d, lp_c
        yf = lat - lp_f
        yd = self._yd - lp_d
        yc = self._yc - lp_c
        w.s_dd += yd * yd
        w.s_fd += yf * yd
        w.s_cc += yc * yc
        w.s_fc += yf * yc
        w.lat_n += 1

    def on_unstable(self) -> None:
        """The stability guard latched: strongest evidence of harm, g falls at once."""
        if self.phase == OFF:
            return
        g = self.gain * UNSTABLE_BACKOFF
        self.gain = 0.0 if g < G_MIN else g
        self.harms += 1
        self.reason = "unstable"
        self._pool_w *= UNSTABLE_BACKOFF     # the pooled estimate led here: trust it less
        self._pool_wg *= UNSTABLE_BACKOFF
        self._wait = RETRY_WINDOWS if self.phase != LATERAL else 0
        self._w.clear()

    # ------------------------------------------------------------------------------------ decisions

    def _close_window(self) -> None:
        w = self._w
        applied_n = w.n - w.shadow_n
        g_w = w.g_sum / applied_n if applied_n > 0 and w.shadow_n * 2 <= w.n else 0.0
        osc = 60.0 * w.swings / w.duration
        rate = math.sqrt(w.rate_sq / w.n) if w.n else math.nan
        figures: dict[str, Any] = {"g": round(float(g_w), 4), "duration_s": round(float(w.duration), 2),
                                   "osc_per_min": _r(osc), "u2_rate_rms": _r(rate), "g_star": None,
                                   "excitation_m": None}
        self.windows += 1
        self._cut_n += w.cuts
        self._cut_time += w.duration
        cuts_per_min = 60.0 * self._cut_n / self._cut_time
        figures["cuts"] = w.cuts
        figures["cuts_per_min"] = _r(cuts_per_min)
        if w.n and w.lat_n >= LAT_COVERAGE * w.n:
            self._lateral_window(w, g_w, figures)
        else:
            self._oscillation_window(g_w, osc, rate, shadow=w.shadow_n * 2 > w.n)
        if self._cut_n >= CUT_MIN_COUNT and cuts_per_min > CUT_MAX_PER_MIN:
            # After the rule, so that its evidence (baseline, pooled estimate) still accumulates.
            self.gain = 0.0
            self.reason = (f"{INTERMITTENT}: the model's checks cut the correction {cuts_per_min:.0f} times "
                           f"a minute, g 0")
        figures["decision"] = self.reason
        self.last_window = figures
        w.clear()

    def _lateral_window(self, w: _Window, g_w: float, figures: dict[str, Any]) -> None:
        self.phase = LATERAL
        if g_w < G_MIN:
            weight = w.s_dd
            estimate = w.s_fd / w.s_dd if w.s_dd > 0.0 else math.nan
        else:
            weight = w.s_cc
            estimate = g_w * (1.0 - w.s_fc / w.s_cc) if w.s_cc > 0.0 else math.nan
        excitation = math.sqrt(weight / w.lat_n)
        figures["excitation_m"] = _r(excitation)
        figures["g_star"] = _r(estimate)
        self._pool_w *= POOL_DECAY
        self._pool_wg *= POOL_DECAY
        if excitation >= EXCITATION_MIN_M and estimate == estimate:
            self._pool_w += weight
            self._pool_wg += weight * max(-1.0, min(2.0, estimate))
        if self._pool_w <= 0.0:
            self.reason = "lateral: too little excitation"
            return
        g_star = self._pool_wg / self._pool_w
        self.g_star = g_star
        g = self.gain
        if g == 0.0 and g_star < G_START:
            self.reason = "lateral: the delay explains too little of the error, g stays 0"
            return
        if g_star > g:
            new = min(g_star, g + self.settings.step, 1.0)
            why = "lateral: the correction explains the error, g up"
        elif g_star < HARM_SHARE * g:
            new = max(g_star, 0.0)
            why = "lateral: the correction adds more error than it removes, g down at once"
        else:
            new = max(g_star, g - FALL_STEP)
            why = "lateral: less of the correction would do better, g down"
        self.gain = 0.0 if new < G_STOP else new
        self.reason = why if self.gain != g else "lateral: hold"

    def _oscillation_window(self, g_w: float, osc: float, rate: float, shadow: bool = False) -> None:
        """No lateral error: pooled swing counts and command rates, at g = 0 and at g ≥ 0.5.

        A window mostly in shadow mode only adds to the baseline (nothing was applied to judge)."""
        w = self._w
        b = self.baseline
        if g_w < G_MIN:
            self._base_swings += w.swings
            self._base_rate_sq += w.rate_sq
            self._base_n += w.n
            b["duration_s"] += w.duration
            b["osc_per_min"] = 60.0 * self._base_swings / b["duration_s"]
            b["u2_rate_rms"] = math.sqrt(self._base_rate_sq / self._base_n)
            self._base_windows += 1
        elif g_w >= JUDGE_GAIN:
            self._on_swings += w.swings
            self._on_rate_sq += w.rate_sq
            self._on_n += w.n
            self._on_time += w.duration
            self._confirm += 1
        if self._wait > 0:                    # after harm: g = 0 and the reason stay for a while
            self._wait -= 1
            return
        if shadow:
            if self._base_windows < BASELINE_WINDOWS:
                self.phase = self.reason = BASELINE
            elif b["osc_per_min"] >= self.settings.osc_try_per_min:
                self.phase, self.reason = OSCILLATION, "oscillation: shadow, baseline only"
            else:
                self.phase = self.reason = CALM
            return
        base_osc = b["osc_per_min"]
        if self._base_windows < BASELINE_WINDOWS or not base_osc >= self.settings.osc_try_per_min:
            self.phase = self.reason = CALM if self._base_windows >= BASELINE_WINDOWS else BASELINE
            self.gain = 0.0
            return
        self.phase = OSCILLATION
        if g_w >= 0.5 and rate > (1.0 + RATE_HARM_AT_ONCE) * b["u2_rate_rms"]:
            self._osc_fail("oscillation: the command got much busier, g to 0")
            return
        if self._confirm >= CONFIRM_WINDOWS:
            on_osc = 60.0 * self._on_swings / self._on_time
            on_rate = math.sqrt(self._on_rate_sq / self._on_n)
            if on_rate > (1.0 + RATE_HARM_SHARE) * b["u2_rate_rms"]:
                self._osc_fail("oscillation: the command got busier, g to 0")
                return
            if on_osc > (1.0 + OSC_HARM_SHARE) * base_osc:
                self._osc_fail("oscillation: grew, g to 0")
                return
            self.reason = "oscillation: no harm seen"
        elif self._confirm:
            self.reason = f"oscillation: judging ({self._confirm} of {CONFIRM_WINDOWS} windows)"
        g = self.gain
        self.gain = min(1.0, g + self.settings.step)
        if self.gain != g:
            self.reason = "oscillation: g up"

    def _osc_fail(self, why: str) -> None:
        self.gain = 0.0
        self.harms += 1
        self.reason = why
        self._confirm = self._on_swings = self._on_n = 0
        self._on_rate_sq = self._on_time = 0.0
        self._wait = RETRY_WINDOWS * min(8, 2 ** (self.harms - 1))

    # ------------------------------------------------------------------------------------ persistence

    def status(self) -> dict[str, Any]:
        """g, the objective, the reason, and the evidence (baseline, pooled g*, last window)."""
        cuts_per_min = 60.0 * self._cut_n / self._cut_time if self._cut_time > 0.0 else math.nan
        return {"g": round(self.gain, 4), "phase": self.phase, "reason": self.reason,
                "g_star": _r(self.g_star), "windows": self.windows, "harms": self.harms,
                "cuts": self._cut_n, "cuts_per_min": _r(cuts_per_min),
                "baseline": {k: _r(v) for k, v in self.baseline.items()}, "last_window": self.last_window}

    def state(self) -> dict[str, Any]:
        """JSON-ready state to persist (the state file's `adaptation` section, one car and model)."""
        return {"g": self.gain, "phase": self.phase, "reason": self.reason,
                "baseline": {k: _r(v) for k, v in self.baseline.items()},
                "pool_w": self._pool_w, "pool_wg": self._pool_wg, "harms": self.harms, "wait": self._wait,
                "baseline_sums": [self._base_swings, self._base_rate_sq, self._base_n, self._base_windows],
                "cut_sums": [self._cut_n, self._cut_time]}

    def restore(self, state: dict[str, Any]) -> bool:
        """Take a persisted state back; False (and nothing changed) when it does not parse."""
        if self.phase == OFF:
            return False
        try:
            g = float(state["g"])
            phase = str(state["phase"])
            baseline = {k: math.nan if state["baseline"][k] is None else float(state["baseline"][k])
                        for k in self.baseline}
            pool_w, pool_wg = float(state["pool_w"]), float(state["pool_wg"])
            harms, wait = int(state.get("harms", 0)), int(state.get("wait", 0))
            sums = state.get("baseline_sums", [0, 0.0, 0, 0])
            swings, rate_sq, n, windows = int(sums[0]), float(sums[1]), int(sums[2]), int(sums[3])
            cuts = state.get("cut_sums", [0, 0.0])     # absent in a state file from before the rule
            cut_n, cut_time = int(cuts[0]), float(cuts[1])
        except (KeyError, TypeError, ValueError, AttributeError):
            return False
        if not (0.0 <= g <= 1.0) or phase not in (LATERAL, OSCILLATION, CALM, BASELINE) \
                or not (pool_w >= 0.0 and math.isfinite(pool_wg)) or not baseline["duration_s"] >= 0.0:
            return False
        self.gain = g
        self.phase = phase
        self.reason = f"{phase}: restored"
        self.baseline = baseline
        self._pool_w, self._pool_wg = pool_w, pool_wg
        self.g_star = pool_wg / pool_w if pool_w > 0.0 else math.nan
        self.harms, self._wait = max(0, harms), max(0, wait)
        if min(swings, n, windows) >= 0 and rate_sq >= 0.0:
            self._base_swings, self._base_rate_sq, self._base_n, self._base_windows = swings, rate_sq, n, windows
        if cut_n >= 0 and cut_time >= 0.0 and math.isfinite(cut_time):
            self._cut_n, self._cut_time = cut_n, cut_time
        return True
# Pass-through reasons under which the loop still ran as it would at g = 0 (baseline evidence):
# compensating (at whatever g), and shadow mode (everything ran, the planner's command went out).
SHADOW = "shadow"
_BASELINE_REASONS = frozenset(("", SHADOW))


class LoopSupervisor:
    """The core's supervisor (contract C): g from the adaptation, `unstable` from the guard.

    `observe(obs)` is called once per model-grid cycle with the core's `GridObservation`; it returns
    the pass-through reason for the following commands ("unstable" while the guard is latched).
    """

    def __init__(self, adaptation: GainAdaptation | None = None, guard: StabilityGuard | None = None):
        self.adaptation = adaptation or GainAdaptation()
        self.guard = guard if guard is not None else StabilityGuard()
        self.gain = self.adaptation.gain
        self.reason = self.adaptation.reason

    def observe(self, obs: Any) -> str | None:
        """One grid cycle: guard first (it may cut g), then the adaptation's window."""
        guard = self.guard
        was = guard.latched
        u1 = obs.u1_applied
        said = guard.update(obs.t, obs.u2, obs.angle, obs.yaw_rate_desired, u1, u1 != 0.0)
        adaptation = self.adaptation
        if guard.latched and not was:
            adaptation.on_unstable()
        reason = obs.reason
        eligible = reason in _BASELINE_REASONS and obs.u1_before_g != 0.0
        self.gain = adaptation.update(obs.t, obs.u2, obs.error, u1, obs.speed, obs.planner_lateral_error,
                                      eligible, reason == SHADOW, reason in MODEL_CHECK_REASONS)
        self.reason = UNSTABLE if said else adaptation.reason
        return said or None

    def status(self) -> dict[str, Any]:
        """The adaptation's status with the guard's under `guard` (for the status record)."""
        return {**self.adaptation.status(), "guard": self.guard.status()}

    def state(self) -> dict[str, Any]:
        """The state file's `adaptation` section: g and its evidence, the guard's reversal baseline."""
        return {"gain": self.adaptation.state(), "guard_baseline_reversals": self.guard.baseline_reversals}

    def restore(self, state: object) -> bool:
        """Take the section back (same model and vehicle: the state file checks the key). False when
        it does not parse (then nothing changed: a fresh start); `object`, not `dict`: whatever the
        file held, a compiled build must not turn a non-dict into a TypeError."""
        if not isinstance(state, dict):
            return False
        gain = state.get("gain")
        if not isinstance(gain, dict) or not self.adaptation.restore(gain):
            return False
        reversals = state.get("guard_baseline_reversals")
        if isinstance(reversals, int) and not isinstance(reversals, bool) and reversals >= -1:
            self.guard.baseline_reversals = reversals
        self.gain = self.adaptation.gain
        self.reason = self.adaptation.reason
        return True
