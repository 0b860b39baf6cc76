"""Stability guard (gateway/guard.py): swings, growth, reversals, saturation, latch and release.

Signals are hand-made on the 0.05 s model grid, plus a compact closed loop (a delayed steering
actuator under a lateral P-D "planner") that a too-strong correction destabilises.
"""

from __future__ import annotations

import math

import pytest

from dbw_gateway.guard import (
    DEFAULT_CALM_TIME_S,
    GROWTH_RATIO,
    REVERSAL_COUNT_MIN,
    SWING_AMPLITUDE_MIN_RAD,
    UNSTABLE,
    EventWindow,
    GuardSettings,
    StabilityGuard,
    SwingTracker,
)

T = 0.05


def _feed(guard: StabilityGuard, signal, *, t0: float = 0.0, applying: bool = True, gamma_d=0.0,
          u1=0.0, theta=None) -> float | None:
    """Feed u2 = θ = signal(t) (or θ = theta(t)); the time of the first `unstable`, or None."""
    first = None
    n = 0
    while True:
        t = t0 + n * T
        value = signal(t)
        if value is None:
            return first
        th = value if theta is None else theta(t)
        gd = gamma_d(t) if callable(gamma_d) else gamma_d
        uu = u1(t) if callable(u1) else u1
        if guard.update(t, value, th, gd, uu, applying) == UNSTABLE and first is None:
            first = t
        n += 1


def test_swing_tracker_reports_amplitude_and_half_period_of_a_triangle():
    tracker = SwingTracker(hysteresis=math.radians(4.0))
    amp = math.radians(20.0)
    swings = []
    for k in range(200):              # triangle: 0 → +A in 0.5 s, → −A in 1 s, ...
        t = k * T
        phase = (t % 2.0)
        x = amp * (phase / 0.5) if phase < 0.5 else amp * (1 - (phase - 0.5) / 0.5) if phase < 1.5 \
            else -amp + amp * (phase - 1.5) / 0.5
        out = tracker.update(t, x)
        if out is not None:
            swings.append(out)
    assert len(swings) >= 6
    for amplitude, half_period in swings:
        assert amplitude == pytest.approx(2 * amp, abs=1e-9)
        assert half_period == pytest.approx(1.0, abs=1e-9)


def test_swing_tracker_ignores_wander_below_the_hysteresis():
    tracker = SwingTracker(hysteresis=math.radians(4.0))
    out = [tracker.update(k * T, math.radians(1.9) * math.sin(k)) for k in range(400)]
    assert all(o is None for o in out)


def test_event_window_counts_only_the_last_window():
    w = EventWindow(window_s=5.0)
    assert w.count(0.0, True) == 1
    assert w.count(1.0, True) == 2
    assert w.count(5.0, False) == 1      # the event at 0.0 has left (0.0 <= 5.0 − 5.0)
    assert w.count(6.5, False) == 0


def _growing(freq_hz: float, a0_deg: float, ratio: float, stop_s: float):
    """A sine whose amplitude grows by `ratio` per half-period, from a0, until stop_s."""
    half = 0.5 / freq_hz
    growth = math.log(ratio) / half

    def signal(t: float):
        if t > stop_s:
            return None
        return math.radians(a0_deg) * math.exp(growth * t) * math.sin(2 * math.pi * freq_hz * t)
    return signal


def test_growing_delay_oscillation_latches_at_the_third_growing_swing():
    # 1 Hz (half-period 0.5 s, the delay oscillation of a 0.2 s actuator), ×1.4 per swing from 6°.
    guard = StabilityGuard(max_correction_rad=math.radians(60))
    signal = _growing(1.0, 6.0, 1.4, 6.0)
    trip = _feed(guard, signal)
    assert trip is not None and guard.cause == "growth"
    # Peaks at t = 0.25 + 0.5 j; amplitudes 6·1.4^(t/0.5) → swings (peak to peak) ≥ 8° from the 1st.
    # Two growths need three swings: the 3rd swing ends at the 4th peak (1.75 s), confirmed a few
    # samples later (hysteresis of the low-passed θ). Within one more swing at most:
    assert trip <= 1.75 + 0.5
    assert guard.latched and guard.trips == 1


def test_a_fast_oscillation_of_u2_that_does_not_die_out_latches():
    # Zero damping: 12° swings of u2 every 0.35 s (the kp = 1.5 limit cycle), θ following.
    guard = StabilityGuard()

    def signal(t: float):
        return None if t > 5.0 else math.radians(6.0) * math.sin(math.pi * t / 0.35)
    trip = _feed(guard, signal)
    assert trip is not None and guard.cause in ("sustained", "reversals")
    assert trip <= 4 * 0.35 + 0.5


def test_fast_wander_of_theta_alone_is_not_a_loop_oscillation():
    # The ECU's rack-load disturbance in a hard curve: θ wanders 10° every 0.4 s, u2 stays calm.
    guard = StabilityGuard()

    def wander(t: float) -> float:
        return math.radians(5.0) * math.sin(math.pi * t / 0.4)
    # The same wander in pass-through first (the car's baseline), then with the correction applied.
    assert _feed(guard, lambda t: None if t > 20 else 0.3, theta=wander, applying=False) is None
    assert _feed(guard, lambda t: None if t > 40 else 0.3, t0=20.0 + T, theta=wander) is None


def test_no_latch_while_the_correction_is_not_applied():
    guard = StabilityGuard()
    assert _feed(guard, _growing(1.0, 6.0, 1.4, 6.0), applying=False) is None


def test_decaying_oscillation_and_slow_manoeuvres_do_not_latch():
    guard = StabilityGuard()
    assert _feed(guard, _growing(1.0, 40.0, 0.7, 8.0)) is None
    # A slow manoeuvre that grows (half-period 1.5 s, beyond the delay-oscillation band).
    guard = StabilityGuard()
    assert _feed(guard, _growing(1.0 / 3.0, 10.0, 1.5, 12.0)) is None


def test_growth_needs_the_minimum_amplitude():
    guard = StabilityGuard()
    small = math.degrees(SWING_AMPLITUDE_MIN_RAD) / 2 / 2.2   # swings stay below the minimum
    assert _feed(guard, _growing(1.0, small, GROWTH_RATIO + 0.1, 2.0)) is None


def test_latch_releases_only_after_straight_and_calm_for_the_configured_time():
    guard = StabilityGuard(GuardSettings(calm_time_s=3.0))
    trip = _feed(guard, _growing(1.0, 6.0, 1.4, 4.0))
    assert trip is not None
    t = 4.0 + T
    # In a curve (|γ_d| above w0) the latch holds however long it is calm.
    for k in range(200):
        assert guard.update(t + k * T, 0.3, 0.3, math.radians(5.0), 0.0, False) == UNSTABLE
    t += 200 * T
    # Straight and calm: released after 3 s, not before.
    released = None
    for k in range(100):
        if guard.update(t + k * T, 0.3, 0.3, 0.0, 0.0, False) == "" and released is None:
            released = k * T
    assert released is not None and 3.0 - T <= released <= 3.0 + 2 * T
    assert not guard.latched and guard.cause == ""


def test_default_calm_time():
    assert GuardSettings().calm_time_s == DEFAULT_CALM_TIME_S


def test_reversals_beyond_the_pass_through_baseline_latch():
    guard = StabilityGuard()
    # Pass-through baseline: a 0.5 Hz oscillation of 15° (2 reversals per 2 s, 5 per 5 s window).
    base = _feed(guard, lambda t: None if t > 20 else math.radians(15) * math.sin(math.pi * t),
                 applying=False)
    assert base is None and 4 <= guard.baseline_reversals <= 6
    # With the correction: a steady 2 Hz oscillation of 10° (no growth): 20 reversals per 5 s.
    trip = _feed(guard, lambda t: None if t > 30 else math.radians(10) * math.sin(4 * math.pi * t),
                 t0=20.0 + T, theta=lambda t: math.radians(10) * math.sin(4 * math.pi * t))
    assert trip is not None and guard.cause in ("reversals", "growth", "sustained")
    assert trip - 20.0 < 5.0


def test_reversals_without_baseline_use_the_absolute_count():
    guard = StabilityGuard()
    freq = (REVERSAL_COUNT_MIN + 3) / 5.0 / 2.0      # a few more reversals per 5 s than the floor
    trip = _feed(guard, lambda t: None if t > 10 else math.radians(12) * math.sin(2 * math.pi * freq * t))
    assert trip is not None and guard.cause in ("reversals", "growth", "sustained")


def test_u1_saturating_in_alternating_directions_latches():
    limit = math.radians(60)
    guard = StabilityGuard(max_correction_rad=limit)

    def u1(t: float) -> float:
        return limit if (t % 1.0) < 0.5 else -limit
    trip = _feed(guard, lambda t: None if t > 3 else 0.0, u1=u1)
    assert trip is not None and guard.cause == "saturation"
    assert trip <= 0.5 + 2 * T


def test_time_going_back_restarts_the_trackers_but_keeps_the_latch():
    guard = StabilityGuard()
    assert _feed(guard, _growing(1.0, 6.0, 1.4, 4.0)) is not None
    assert guard.update(0.0, 0.0, 0.0, 0.0, 0.0, False) == UNSTABLE
    assert guard.latched


def test_disabled_guard_never_objects():
    guard = StabilityGuard(GuardSettings(enabled=False))
    assert _feed(guard, _growing(1.0, 6.0, 1.4, 6.0)) is None


@pytest.mark.parametrize("bad", [0.0, -1.0, math.nan, math.inf])
def test_settings_reject_bad_values(bad):
    with pytest.raises(ValueError, match="guard.calm_time_s"):
        GuardSettings(calm_time_s=bad)
    with pytest.raises(ValueError, match="guard.half_period_max_s"):
        GuardSettings(half_period_max_s=bad)


# ---------------------------------------------------------------------------------------- closed loop

class CompactLoop:
    """A lateral loop with a delayed steering actuator, on the 0.05 s grid (SI, steering-wheel rad).

    Planner: u2 = −(kp_y·y + kd_y·ẏ) (a delay-naive P-D on the lateral offset); actuator: θ = u(t − τ);
    vehicle: ÿ = v²/(L·ratio)·θ. The correction stands in for eq. (5) on a perfect predictor:
    u1 = g·kc·(u2(t) − θ(t + τ) predicted as u2(t − τ)…) = g·kc·(u2(t) − u2(t − τ)); kc = 1 removes the
    delay's error, kc ≫ 1 over-corrects and destabilises the loop.
    """

    def __init__(self, kc: float, tau_s: float = 0.2, speed: float = 8.3):
        self.kc = kc
        self.n_tau = round(tau_s / T)
        self.k = speed * speed / (2.85 * 14.8)
        self.y, self.vy = 0.5, 0.0
        self.u_hist = [0.0] * self.n_tau
        self.u2_hist = [0.0] * self.n_tau
        self.theta = 0.0

    def step(self, g: float, passthrough: bool) -> tuple[float, float, float]:
        """One cycle: (u2, θ, u sent)."""
        u2 = -(2.0 * self.y + 1.2 * self.vy)
        u1 = 0.0 if passthrough else g * self.kc * (u2 - self.u2_hist[0])
        u = u2 + u1
        self.theta = self.u_hist[0]
        self.u_hist = self.u_hist[1:] + [u]
        self.u2_hist = self.u2_hist[1:] + [u2]
        self.vy += self.k * self.theta * T
        self.y += self.vy * T
        return u2, self.theta, u


def test_a_correction_that_destabilises_the_loop_is_dropped_within_one_swing_and_u_is_u2():
    loop = CompactLoop(kc=2.6)
    guard = StabilityGuard(max_correction_rad=math.radians(60))
    first = None
    cause = ""
    sent = []
    swing_s = None
    for k in range(600):
        t = k * T
        passthrough = guard.latched
        u2, theta, u = loop.step(1.0, passthrough)
        sent.append((passthrough, u, u2))
        guard.update(t, u2, theta, 0.0, u - u2, not passthrough)
        if guard.latched and first is None:
            first, cause = k, guard.cause
        if swing_s is None and abs(u2) > math.radians(8.0) and k > 20:
            swing_s = t                  # the oscillation is first 8° big here
    assert first is not None, "the over-correcting loop must trip the guard"
    assert cause in ("growth", "reversals", "saturation")
    # Latched within one swing (≈ 0.5 s half-period) of three swings of the oscillation's onset.
    assert first * T - swing_s <= 3 * 0.5 + 0.5
    # While latched the command is the planner's own, exactly.
    latched = [(u, u2) for p, u, u2 in sent[first + 1:] if p]
    assert len(latched) > 20 and all(u == u2 for u, u2 in latched)


def test_a_matched_correction_on_the_same_loop_does_not_trip():
    loop = CompactLoop(kc=1.0)
    guard = StabilityGuard(max_correction_rad=math.radians(60))
    for k in range(600):
        u2, theta, u = loop.step(1.0, False)
        assert guard.update(k * T, u2, theta, 0.0, u - u2, True) == ""
