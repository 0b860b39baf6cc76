"""The rate-independent core: the model and eq. (5) on the model's grid T at any command rate, limits
per second of real time, anti-windup, and the supervisor seam (u1 = schedule gain × g × output)."""

from __future__ import annotations

import dataclasses
import math
import random

import pytest

from dbw_gateway.compensator import PiPdCompensator
from dbw_gateway.core import GatewayCore, GridObservation
from dbw_gateway.safety import SafetyLimits
from tests.test_core import DEG, KP, LIMITS, RATIO, ROLES, W0, L, T, error_model, report


class Recorder:
    """A supervisor that records what the core shows it and applies a fixed g."""

    def __init__(self, gain: float = 1.0, say: str | None = None):
        self.gain = gain
        self.say = say
        self.seen: list[GridObservation] = []

    def observe(self, obs: GridObservation) -> str | None:
        self.seen.append(dataclasses.replace(obs))       # a copy: the core updates obs in place
        return self.say


def make(predictor, *, ki=0.5, kd=0.05, limits=LIMITS, supervisor=None, **kwargs) -> GatewayCore:
    return GatewayCore(roles=ROLES, predictor=predictor, compensator=PiPdCompensator(KP, ki, kd, T, W0),
                       limits=limits, period_s=T, wheelbase_m=L, steer_ratio=RATIO, supervisor=supervisor,
                       **kwargs)


def grid_signals(k: int) -> tuple[float, float]:
    """(u2, θ) of grid interval k: a steer whose peaks are curves (|γ_d| > w0 at 3 m/s), θ lagging 4T."""
    u2 = 0.6 * math.sin(0.15 * k)
    angle = 0.6 * math.sin(0.15 * (k - 4))
    return u2, angle


def drive(tmp_path, rate_hz: float, seconds: float = 6.0, supervisor=None):
    """Commands at rate_hz, signals constant over each grid interval [kT, (k+1)T).

    Returns per grid interval k: (compensator output before g from the supervisor's view, u1 applied
    at the last command of the interval, ê, mode).
    """
    rec = supervisor or Recorder()
    core = make(error_model(tmp_path, taps=3), supervisor=rec)
    last_in_interval: dict[int, tuple[float, str]] = {}
    for j in range(round(seconds * rate_hz)):
        now = j / rate_hz
        k = math.floor(now / T + 1e-9)
        u2, angle = grid_signals(k)
        report(core, now, angle=angle, speed=3.0)
        r = core.on_command(u2, True, now)
        assert r.send
        last_in_interval[k] = (r.u1, r.mode)
    grid = {round(o.t / T): (o.u1_before_g, o.e_hat, o.reason) for o in rec.seen}
    return grid, last_in_interval, core


def test_same_u1_on_the_grid_at_20_50_and_100_hz(tmp_path):
    g20, last20, core20 = drive(tmp_path, 20.0)
    assert core20.grid_cycles == len(g20) == 120
    modes = {m for _, m in last20.values()}
    assert {"PI", "PD"} <= modes                         # both branches and their switches ran
    assert sum(1 for _, _, reason in g20.values() if reason == "") > 100
    for rate in (50.0, 100.0):
        g, last, core = drive(tmp_path, rate)
        assert core.grid_cycles == 120                   # one grid cycle per T, not per command
        assert sorted(g) == sorted(g20)
        for k in g20:
            u1_grid, e_hat, reason = g[k]
            assert reason == g20[k][2], (rate, k)
            assert u1_grid == pytest.approx(g20[k][0], abs=1e-12), (rate, k)
            if not math.isnan(g20[k][1]):
                assert e_hat == pytest.approx(g20[k][1], abs=1e-6), (rate, k)
            # applied u1 at the end of each interval: the rate limit (not binding here) caught up
            assert last[k][0] == pytest.approx(last20[k][0], abs=1e-9), (rate, k)
            assert last[k][1] == last20[k][1], (rate, k)


def test_jittery_20_hz_keeps_one_grid_cycle_per_command_at_exact_grid_times(tmp_path):
    rng = random.Random(7)
    rec = Recorder()
    core = make(error_model(tmp_path, taps=3), supervisor=rec)
    n = 200
    for k in range(n):
        now = k * T + rng.uniform(-0.012, 0.012)       # ±12 ms around a 20 Hz planner
        report(core, now, angle=0.0, speed=3.0)
        core.on_command(0.05, True, now)
    assert core.grid_cycles == n
    times = [o.t for o in rec.seen]
    steps = {round((b - a) / T, 9) for a, b in zip(times, times[1:], strict=False)}
    assert steps == {1.0}


def test_a_planner_slower_than_the_grid_integrates_over_true_time(tmp_path):
    # 10 Hz commands: each grid cycle is 2T after the last; I grows by 2T·ê per command
    core = make(error_model(tmp_path, taps=1), ki=1.0, kd=0.0)
    for j in range(6):
        now = j * 0.1
        report(core, now, angle=0.0, speed=3.0)
        core.on_command(0.05, True, now)                 # ê = 0.05, PI (γ_d small)
    # first compensated sample integrates T (fresh start), then 5 × 0.1 s
    assert core.compensator.integral == pytest.approx(0.05 * (T + 5 * 0.1))


def test_every_command_is_answered_with_the_latest_u1(tmp_path):
    core = make(error_model(tmp_path, taps=1), ki=0.0, kd=0.0)
    out = []
    for j in range(30):                                   # 100 Hz
        now = j * 0.01
        report(core, now, angle=0.0, speed=3.0)
        out.append(core.on_command(0.05, True, now))
    assert all(r.send and r.reason == "" for r in out)
    assert out[-1].u1 == pytest.approx(KP * 0.05)        # ramped in, then held between grid cycles
    assert out[-1].u == pytest.approx(0.05 + KP * 0.05)


def test_commands_1ms_apart_move_u1_at_the_configured_rate_per_second(tmp_path):
    # The adversarial test's burst: commands 1 ms apart took u1 0 → 5° in 10.5 ms against 40 °/s.
    rate = 40 * DEG
    limits = SafetyLimits(max_correction_rad=60 * DEG, max_correction_rate_rad_s=rate,
                          max_command_rad=470 * DEG, max_lateral_accel_m_s2=5.0, staleness_s=0.1)
    core = make(error_model(tmp_path, taps=1), ki=0.0, kd=0.0, limits=limits)
    for k in range(3):                                   # 20 Hz, compensating, ê = 0
        report(core, k * T, angle=0.0, speed=3.0)
        assert core.on_command(0.0, True, k * T).reason == ""
    prev_t, prev_u1 = 2 * T, 0.0
    times = [3 * T + 0.001 * j for j in range(12)]      # from the next grid time on, 1 ms apart
    for now in times:
        report(core, now, angle=0.0, speed=3.0)
        r = core.on_command(0.2, True, now)              # ê = 0.2: wants u1 = 0.1 rad = 5.7°
        assert r.reason == ""
        assert abs(r.u1 - prev_u1) <= rate * (now - prev_t) + 1e-12
        prev_t, prev_u1 = now, r.u1
    # one full period's step at the grid command (50 ms since the last one), then 1 ms worth each
    assert prev_u1 == pytest.approx(rate * (T + 0.011), rel=1e-9)     # 2.44°, not 5.7°
    assert core.grid_cycles == 4


# --------------------------------------------------------------------------- anti-windup


def test_no_windup_while_the_gain_schedule_holds_u1_at_zero(tmp_path):
    # The example: 0.05 rad held for 20 s below the fade-in speed (gain 0) left I ≈ 1 rad·s,
    # and u1 reached the 60° cap in 9 cycles after the car sped up. Now I stays 0 and, after the
    # speed-up, u1 = kp·ê + ki·T·ê = 0.025 + 0.5·0.0025 = 0.02625 rad at the first full-gain cycle.
    core = make(error_model(tmp_path, taps=1), ki=0.5, kd=0.0, gain_schedule_m_s=(15 / 3.6, 25 / 3.6))
    for k in range(400):
        report(core, k * T, angle=0.0, speed=3.0)
        r = core.on_command(0.05, True, k * T)
        assert r.reason == "" and r.u1 == 0.0 and r.record["gain"] == 0.0
    assert core.compensator.integral == 0.0
    report(core, 400 * T, angle=0.0, speed=10.0)
    r = core.on_command(0.05, True, 400 * T)
    assert r.record["gain"] == 1.0 and r.mode == "PI"
    assert r.u1 == pytest.approx(0.5 * 0.05 + 0.5 * T * 0.05, abs=1e-7)


def test_half_scheduled_gain_integrates_half(tmp_path):
    # speed in the middle of the fade-in band: gain 0.5, so I grows by 0.5·T·ê per cycle
    core = make(error_model(tmp_path, taps=1), ki=0.5, kd=0.0, gain_schedule_m_s=(2.0, 4.0))
    for k in range(10):
        report(core, k * T, angle=0.0, speed=3.0)
        r = core.on_command(0.05, True, k * T)
    assert r.record["gain"] == pytest.approx(0.5)
    assert core.compensator.integral == pytest.approx(10 * 0.5 * T * 0.05, abs=1e-9)
    assert r.u1 == pytest.approx(0.5 * (0.5 * 0.05 + 0.5 * core.compensator.integral), abs=1e-7)


def test_no_windup_while_the_gate_clips_u1(tmp_path):
    # |u1| ≤ 0.02 rad but kp·ê = 0.025: clipped every cycle. The increment of each sample is taken
    # back before the next, so I never exceeds one sample's T·ê = 0.0025 rad·s (unclamped it would be
    # 100·0.0025 = 0.25). When ê drops to 0.01 (no clipping), u1 = 0.005 + 0.5·(T·0.01) = 0.00525.
    limits = SafetyLimits(max_correction_rad=0.02, max_correction_rate_rad_s=400 * DEG,
                          max_command_rad=470 * DEG, max_lateral_accel_m_s2=5.0, staleness_s=0.1)
    core = make(error_model(tmp_path, taps=1), ki=0.5, kd=0.0, limits=limits)
    for k in range(100):
        report(core, k * T, angle=0.0, speed=3.0)
        r = core.on_command(0.05, True, k * T)
        assert r.u1 == pytest.approx(0.02) and core.compensator.integral <= T * 0.05 + 1e-9
    assert core.compensator.integral * 0.5 <= limits.max_correction_rad
    report(core, 100 * T, angle=0.04, speed=3.0)
    r = core.on_command(0.05, True, 100 * T)
    assert r.u1 == pytest.approx(0.5 * 0.01 + 0.5 * T * 0.01, abs=1e-7)


def test_integrator_is_clamped_to_the_correction_limit(tmp_path):
    # a correction limit of 0.05 rad with ki = 1: |I| ≤ 0.05 rad·s whatever happens
    limits = SafetyLimits(max_correction_rad=0.05, max_correction_rate_rad_s=400 * DEG,
                          max_command_rad=470 * DEG, max_lateral_accel_m_s2=5.0, staleness_s=0.1)
    core = make(error_model(tmp_path, taps=1), ki=1.0, kd=0.0, limits=limits)
    assert core.compensator.integral_limit == pytest.approx(0.05)


# --------------------------------------------------------------------------- the supervisor seam


def test_supervisor_gain_scales_the_applied_share(tmp_path):
    rec = Recorder(gain=0.5)
    core = make(error_model(tmp_path, taps=1), ki=0.0, kd=0.0, supervisor=rec)
    for k in range(6):
        report(core, k * T, angle=0.0, speed=3.0)
        r = core.on_command(0.1, True, k * T)
    assert r.u1 == pytest.approx(0.5 * KP * 0.1)              # u1 = schedule 1 × g 0.5 × kp·ê
    last = rec.seen[-1]
    assert last.u1_before_g == pytest.approx(KP * 0.1) and last.u1_applied == pytest.approx(r.u1)
    assert last.error == pytest.approx(0.1) and last.speed == 3.0 and last.reason == ""
    assert math.isnan(last.planner_lateral_error)
    assert len(rec.seen) == 6


@pytest.mark.parametrize("gain", [math.nan, -0.1, 1.5])
def test_a_supervisor_gain_outside_0_1_means_no_correction(tmp_path, gain):
    core = make(error_model(tmp_path, taps=1), ki=0.0, kd=0.0, supervisor=Recorder(gain=gain))
    for k in range(4):
        report(core, k * T, angle=0.0, speed=3.0)
        r = core.on_command(0.1, True, k * T)
    assert r.reason == "" and r.u1 == 0.0


def test_supervisor_objection_is_a_counted_passthrough_reason(tmp_path):
    rec = Recorder(say="unstable")
    core = make(error_model(tmp_path, taps=1), ki=0.0, kd=0.0, supervisor=rec)
    results = []
    for k in range(4):
        report(core, k * T, angle=0.0, speed=3.0)
        results.append(core.on_command(0.1, True, k * T))
    assert [r.reason for r in results] == ["", "unstable", "unstable", "unstable"]
    assert results[-1].u == 0.1 and core.counters["unstable"] == 3
    rec.say = "made_up_reason"                                # unknown reasons count as unstable
    report(core, 4 * T, angle=0.0, speed=3.0)
    core.on_command(0.1, True, 4 * T)
    report(core, 5 * T, angle=0.0, speed=3.0)
    assert core.on_command(0.1, True, 5 * T).reason == "unstable"


def test_planner_lateral_error_is_stored_like_any_report_role(tmp_path):
    rec = Recorder()
    core = GatewayCore(roles=ROLES + ("planner_lateral_error",), predictor=error_model(tmp_path, taps=1),
                       compensator=PiPdCompensator(KP, 0.0, 0.0, T, W0), limits=LIMITS, period_s=T,
                       wheelbase_m=L, steer_ratio=RATIO, supervisor=rec)
    core.on_report({"planner_lateral_error": -0.12}, 0.0)
    report(core, 0.0, angle=0.0, speed=3.0)
    core.on_command(0.1, True, 0.0)
    assert rec.seen[-1].planner_lateral_error == -0.12


def test_planner_lateral_error_is_a_known_optional_role():
    from dbw_gateway.roles import OPTIONAL_ROLES
    assert "planner_lateral_error" in OPTIONAL_ROLES


# --------------------------------------------------------------------------- shadow mode


def _pair(tmp_path, **kwargs):
    on = make(error_model(tmp_path, taps=3), **kwargs)
    shadow = make(error_model(tmp_path, taps=3), mode="shadow", **kwargs)
    return on, shadow


def test_shadow_sends_u2_exactly_and_publishes_the_u1_it_would_have_sent(tmp_path):
    # the same inputs to an `on` core and a `shadow` core: the shadow one sends u2 bit for bit, and
    # its u1_shadow is exactly the on core's u1 (the compensator and gate run as if applied). The
    # signals are scripted (open loop), so the residual monitor, which expects the applied u1 in θ,
    # is kept out of the comparison with a loose limit.
    on, shadow = _pair(tmp_path, gain_schedule_m_s=(1.0, 4.0), residual_limit_rad=10.0)
    compared = 0
    for j in range(300):
        now = j * 0.02                                    # 50 Hz: grid and rate limits at work
        k = math.floor(now / T + 1e-9)
        u2, angle = grid_signals(k)
        for core in (on, shadow):
            report(core, now, angle=angle, speed=3.0)
        a = on.on_command(u2, True, now)
        b = shadow.on_command(u2, True, now)
        assert b.send and b.u == u2 and b.u1 == 0.0 and b.record["u"] == u2
        if a.reason == "":
            assert b.reason == "shadow" and b.mode == "passthrough"
            assert b.record["u1_shadow"] == a.u1 and a.record["u1_shadow"] is None
            compared += a.u1 != 0.0
        else:
            assert b.reason == a.reason and b.record["u1_shadow"] is None
    assert compared > 200
    assert shadow.counters["shadow"] == on.counters["compensated"] and shadow.counters["compensated"] == 0


def test_shadow_residual_monitor_knows_nothing_was_applied(tmp_path):
    # in shadow the plant got u2: the residual is judged against u1 = 0 applied
    shadow = make(error_model(tmp_path, taps=1), ki=0.0, kd=0.0, mode="shadow")
    for k in range(30):
        report(shadow, k * T, angle=0.0, speed=3.0)
        shadow.on_command(0.1, True, k * T)               # ê = 0.1 and the error stays 0.1: perfect
    assert shadow.residual_rms == pytest.approx(0.0, abs=1e-6)


def test_mode_off_is_disabled_and_set_mode_checks_its_word(tmp_path):
    core = make(error_model(tmp_path, taps=1), mode="off")
    report(core, 0.0, angle=0.0, speed=3.0)
    assert core.on_command(0.1, True, 0.0).reason == "disabled"
    with pytest.raises(ValueError):
        core.set_mode("maybe")


def test_online_verdict_is_a_counted_passthrough_reason(tmp_path):
    from dbw_gateway.online import DelayEstimate
    core = make(error_model(tmp_path, taps=1), ki=0.0, kd=0.0)
    for k in range(3):
        report(core, k * T, angle=0.0, speed=3.0)
        assert core.on_command(0.1, True, k * T).reason == ""
    core.online.delay.estimate = DelayEstimate(0.45, 0.99, 40.0, True)   # the model's τ is 0.2 s
    core.online.reason = core.online.verdict()
    report(core, 3 * T, angle=0.0, speed=3.0)
    r = core.on_command(0.1, True, 3 * T)
    assert r.reason == "delay_mismatch" and r.u == 0.1 and core.counters["delay_mismatch"] == 1


def test_the_core_feeds_the_online_estimators_on_the_grid(tmp_path):
    # 100 Hz commands, θ following u with 0.25 s delay: the delay estimator gets one sample per T,
    # the fit monitor pairs ê made τ ago with the error realised now
    core = make(error_model(tmp_path, taps=1), ki=0.0, kd=0.0, mode="shadow")
    for j in range(round(40.0 / 0.01)):
        now = j * 0.01
        u2 = 0.3 * math.sin(2 * math.pi * 0.2 * now) + 0.1 * math.sin(2 * math.pi * 0.53 * now)
        angle = 0.3 * math.sin(2 * math.pi * 0.2 * (now - 0.25)) + 0.1 * math.sin(2 * math.pi * 0.53 * (now - 0.25))
        report(core, now, angle=angle, speed=5.0)
        core.on_command(u2, True, now)
    assert core.online.refreshes == 0                     # the core itself never does the numpy work
    core.online.refresh(core.online.snapshot())
    status = core.online.status()
    assert len(core.online.delay.snapshot()) == core.grid_cycles
    assert status["delay_s"] == pytest.approx(0.25, abs=0.015)
    assert status["fit_samples_s"] > 30.0 and status["cc"] is not None
