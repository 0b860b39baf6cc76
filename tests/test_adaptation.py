"""Gain adaptation (gateway/adaptation.py): windows, the lateral estimate, the oscillation rule,
the guard's cut, persistence, and the supervisor seam.

The lateral cases build the planner's lateral error from the steering error e = u2 − θ the way the
physics does (lateral acceleration v²·e/(L·ratio), integrated twice), independently of the class.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dbw_gateway.adaptation import (
    CALM,
    CUT_MAX_PER_MIN,
    FALL_STEP,
    G_MIN,
    HARM_SHARE,
    INTERMITTENT,
    LATERAL,
    OFF,
    OSCILLATION,
    UNSTABLE_BACKOFF,
    AdaptationSettings,
    GainAdaptation,
    LoopSupervisor,
)
from dbw_gateway.core import GridObservation
from dbw_gateway.guard import StabilityGuard

T = 0.05
L, RATIO, V = 2.85, 14.8, 8.3


def _steering_error(n: int, seed: int = 1) -> np.ndarray:
    """A smooth, zero-mean steering error (rad of steering wheel), like u2 − θ on a winding road."""
    rng = np.random.default_rng(seed)
    e = np.zeros(n)
    x = 0.0
    for k in range(n):                       # OU process, 0.5 s correlation, ≈ 0.1 rad std
        x += -x * T / 0.5 + 0.1 * math.sqrt(2 * T / 0.5) * rng.standard_normal()
        e[k] = x
    return e


def _delay_displacement(e: np.ndarray) -> np.ndarray:
    """Lateral displacement the late wheel causes: −∫∫ v²·e/(L·ratio), leaky over 0.5 s (m)."""
    v = y = 0.0
    out = np.zeros(len(e))
    for k, ek in enumerate(e):
        v += (-V * V * ek / (L * RATIO) - v / 0.5) * T
        y += v * T - y * T / 0.5
        out[k] = y
    return out


def _drive(adapt: GainAdaptation, seconds: float, lateral_share: float, *, t0: float = 0.0,
           with_lateral: bool = True, seed: int = 1, cut_every_s: float = math.inf) -> list[float]:
    """Feed a drive whose lateral error is `lateral_share` × the delay's displacement (+ noise).

    `cut_every_s`: every so often one cycle in which a model check holds the correction back."""
    n = int(seconds / T)
    e = _steering_error(n, seed)
    y = lateral_share * _delay_displacement(e)
    rng = np.random.default_rng(seed + 100)
    y = y + 0.002 * rng.standard_normal(n)
    gains = []
    for k in range(n):
        lat = float(y[k]) if with_lateral else math.nan
        cut = k > 0 and int(k * T / cut_every_s) != int((k - 1) * T / cut_every_s)
        gains.append(adapt.update(t0 + k * T, 0.1 * math.sin(0.3 * k * T), float(e[k]), 0.0, V, lat, not cut,
                                  model_check=cut))
    return gains


def test_starts_at_zero_and_rises_when_the_delay_explains_the_lateral_error():
    adapt = GainAdaptation(AdaptationSettings(window_s=15.0, step=0.5))
    assert adapt.gain == 0.0
    _drive(adapt, 15.5, 1.0)
    assert adapt.phase == LATERAL
    assert adapt.g_star == pytest.approx(1.0, abs=0.15)
    assert adapt.gain == pytest.approx(0.5)              # rises by at most one step per window
    assert "g up" in adapt.reason


def test_stays_out_when_the_delay_holds_the_error_back():
    # Corner cutting: the late wheel's displacement points against the error → removing it hurts.
    adapt = GainAdaptation()
    gains = _drive(adapt, 60.0, -0.5)
    assert max(gains) == 0.0
    assert adapt.g_star < 0.0


def test_partial_explanation_gives_a_partial_gain():
    adapt = GainAdaptation(AdaptationSettings(step=1.0))
    _drive(adapt, 16.0, 0.6)
    assert adapt.gain == pytest.approx(0.6, abs=0.12)


def test_a_delay_that_explains_under_half_of_the_error_is_not_worth_a_correction():
    # g* ≈ 0.35: the most a correction could remove (S·g*²) is within one manoeuvre's scatter.
    adapt = GainAdaptation(AdaptationSettings(step=1.0))
    _drive(adapt, 64.0, 0.35)
    assert adapt.g_star == pytest.approx(0.35, abs=0.1) and adapt.gain == 0.0
    assert "too little" in adapt.reason


def test_too_little_excitation_decides_nothing():
    adapt = GainAdaptation()
    n = int(40 / T)
    for k in range(n):                      # straight and calm: e and lateral error ~ 0
        adapt.update(k * T, 0.0, 1e-5 * math.sin(k), 0.0, V, 1e-5 * math.cos(k), True)
    assert adapt.gain == 0.0 and "too little excitation" in adapt.reason


def test_ineligible_cycles_and_low_speed_do_not_count():
    adapt = GainAdaptation()
    for k in range(int(40 / T)):
        adapt.update(k * T, 0.3 * math.sin(k * T * 6), 0.05, 0.0, V, 0.1, False)
        adapt.update(40 + k * T, 0.3 * math.sin(k * T * 6), 0.05, 0.0, 1.0, 0.1, True)
    assert adapt.windows == 0 and adapt.gain == 0.0


def _oscillating(adapt: GainAdaptation, seconds: float, t0: float, swing_hz: float,
                 amplitude_deg: float = 20.0, cut_every_s: float = math.inf) -> None:
    """No lateral error; u2 swings ±amplitude_deg at swing_hz (0 = calm); a model-check cut every so often."""
    for k in range(int(seconds / T)):
        t = t0 + k * T
        u2 = math.radians(amplitude_deg) * math.sin(2 * math.pi * swing_hz * t) if swing_hz else 0.0
        cut = k > 0 and int(k * T / cut_every_s) != int((k - 1) * T / cut_every_s)
        adapt.update(t, u2, 0.01, 0.0, V, math.nan, not cut, model_check=cut)


def test_without_lateral_error_a_calm_baseline_stays_out():
    adapt = GainAdaptation()
    _oscillating(adapt, 61.0, 0.0, 0.1)        # 12 swings a minute: calm
    assert adapt.phase == CALM and adapt.gain == 0.0


def test_without_lateral_error_an_oscillating_baseline_is_tried_and_kept_without_harm():
    adapt = GainAdaptation(AdaptationSettings(window_s=15.0, step=0.5))
    _oscillating(adapt, 60.5, 0.0, 0.5)        # 60 swings a minute at g = 0, four windows pooled
    assert adapt.phase == OSCILLATION and adapt.gain == 0.5
    _oscillating(adapt, 15.0, 60.5, 0.1)       # one window at g = 0.5: not judged, g up
    assert adapt.gain == 1.0 and adapt.reason == "oscillation: g up"
    _oscillating(adapt, 91.0, 75.5, 0.1)       # six windows at g = 1 without harm
    assert adapt.gain == 1.0 and adapt.reason == "oscillation: no harm seen"


def test_without_lateral_error_an_oscillation_that_stays_sends_g_back_to_zero():
    adapt = GainAdaptation(AdaptationSettings(window_s=15.0, step=0.5))
    _oscillating(adapt, 60.5, 0.0, 0.3)        # 36 swings a minute at g = 0
    _oscillating(adapt, 106.0, 60.5, 0.4, 15.0)  # 48 a minute at g = 0.5 and 1, same RMS rate: it grew
    assert adapt.gain == 0.0 and "grew" in adapt.reason and adapt.harms == 1


def test_without_lateral_error_the_judgement_is_pooled_not_one_lucky_window():
    # One busy stretch of road at g = 1 looks like grown swings on its own; pooled with the windows
    # around it, the swings are the baseline's and g stays.
    adapt = GainAdaptation(AdaptationSettings(window_s=15.0, step=0.5))
    _oscillating(adapt, 60.5, 0.0, 0.5)
    _oscillating(adapt, 15.0, 60.5, 0.5)       # g = 0.5
    assert adapt.gain == 1.0
    _oscillating(adapt, 15.0, 75.5, 0.7, 14.0)  # g = 1, a busier window (84 a minute): not judged alone
    assert adapt.gain == 1.0 and adapt.reason == "oscillation: judging (1 of 6 windows)"
    _oscillating(adapt, 76.0, 90.5, 0.45, 20.0)  # five more (54 a minute): pooled 59 against 60
    assert adapt.gain == 1.0 and adapt.reason == "oscillation: no harm seen"


def test_without_lateral_error_a_much_busier_command_ends_the_try_at_once():
    adapt = GainAdaptation(AdaptationSettings(window_s=15.0, step=0.5))
    _oscillating(adapt, 60.5, 0.0, 0.3)        # 36 swings a minute
    assert adapt.gain == 0.5
    _oscillating(adapt, 15.0, 60.5, 1.0)       # one window at g = 0.5 with 3.3× the command's rate
    assert adapt.gain == 0.0 and "much busier" in adapt.reason


# ---------------------------------------------------------------------- cuts by the model's checks
# (the hydraulic actuator at τ 0.1 s: the range check cut the live correction 14-19 times a minute and
# the DLC's max error got 6-9 % worse at g = 1 while every eligible window looked helpful)

def test_a_correction_the_model_keeps_cutting_gets_no_gain_with_the_lateral_error():
    clean = GainAdaptation(AdaptationSettings(window_s=15.0, step=0.5))
    _drive(clean, 46.0, 1.0)                         # the delay explains the error: g rises
    assert clean.gain > 0.9
    cut = GainAdaptation(AdaptationSettings(window_s=15.0, step=0.5))
    gains = _drive(cut, 46.0, 1.0, cut_every_s=3.0)  # the same drive, the model's checks cut 20 times a minute
    assert max(gains) == 0.0 and cut.reason.startswith(INTERMITTENT)
    assert cut.g_star == pytest.approx(1.0, abs=0.2)  # the lateral evidence still accumulates
    assert cut.status()["cuts_per_min"] == pytest.approx(20.0, rel=0.1)


def test_a_correction_the_model_keeps_cutting_gets_no_gain_without_the_lateral_error():
    adapt = GainAdaptation(AdaptationSettings(window_s=15.0, step=0.5))
    _oscillating(adapt, 120.5, 0.0, 0.5, cut_every_s=4.0)  # an oscillating baseline, 15 cuts a minute
    assert adapt.gain == 0.0 and adapt.reason.startswith(INTERMITTENT)
    assert adapt.baseline["osc_per_min"] > 25.0     # the try's evidence is there; the cuts veto it


def test_rare_cuts_leave_the_gain_alone():
    adapt = GainAdaptation(AdaptationSettings(window_s=15.0, step=0.5))
    every = 60.0 / (0.5 * CUT_MAX_PER_MIN)           # half the limit
    _drive(adapt, 46.0, 1.0, cut_every_s=every)
    assert adapt.gain > 0.9 and not adapt.reason.startswith(INTERMITTENT)


def test_a_run_of_model_check_cycles_is_one_cut_and_other_reasons_are_none():
    adapt = GainAdaptation(AdaptationSettings(window_s=15.0))
    for k in range(int(61.0 / T)):
        phase = k % 40                               # every 2 s: 10 cycles held back by a model check
        held = 20 <= phase < 30                      # (one cut), then 5 cycles stale (no cut)
        stale = 30 <= phase < 35
        adapt.update(k * T, 0.0, 0.01, 0.0, V, math.nan, not (held or stale), model_check=held)
    # one cut per 2 s, of which 1.25 s eligible: 48 a minute of eligible driving (not one per cycle: 480)
    assert adapt.windows >= 2 and adapt.status()["cuts_per_min"] == pytest.approx(48.0, rel=0.05)
    other = GainAdaptation(AdaptationSettings(window_s=15.0))
    for k in range(int(61.0 / T)):
        off = k % 40 >= 30                           # not eligible for another reason: no cut
        other.update(k * T, 0.0, 0.01, 0.0, V, math.nan, not off)
    assert other.windows >= 2 and other.status()["cuts"] == 0


def test_cut_evidence_survives_a_restart_and_an_older_state_still_restores():
    adapt = GainAdaptation(AdaptationSettings(window_s=15.0, step=0.5))
    _drive(adapt, 31.0, 1.0, cut_every_s=3.0)
    state = json.loads(json.dumps(adapt.state()))
    fresh = GainAdaptation(AdaptationSettings(window_s=15.0, step=0.5))
    assert fresh.restore(state) and fresh.status()["cuts"] == adapt.status()["cuts"] >= 10
    _drive(fresh, 16.0, 1.0, t0=100.0)               # one clean window does not outweigh the pooled cuts
    assert fresh.gain == 0.0 and fresh.reason.startswith(INTERMITTENT)
    older = {k: v for k, v in state.items() if k != "cut_sums"}
    assert GainAdaptation().restore(older)


def test_supervisor_counts_a_model_check_after_a_live_correction_as_a_cut():
    sup = LoopSupervisor(GainAdaptation(AdaptationSettings(window_s=15.0)), StabilityGuard())
    obs = GridObservation()
    for k in range(int(31.0 / T)):
        obs.t, obs.u2, obs.angle, obs.yaw_rate_desired = k * T, 0.0, 0.0, 0.0
        obs.speed, obs.error, obs.u1_applied, obs.u1_before_g = V, 0.01, 0.0, 0.02
        obs.reason = "out_of_range" if k % 20 == 10 else ("stale_reports" if k % 20 == 15 else "")
        sup.observe(obs)
    # out_of_range once a second (stale_reports is no cut), 0.9 s of it eligible: 66.7 a minute
    status = sup.status()
    assert status["cuts_per_min"] == pytest.approx(66.7, rel=0.05)
    assert sup.gain == 0.0 and sup.reason.startswith(INTERMITTENT)


def _drive_corrected(adapt: GainAdaptation, seconds: float, share_of_correction: float, *, seed: int = 3) -> None:
    """Feed a drive at the adapter's gain g in which the correction reaches the car and the planner's
    lateral error is `share_of_correction` × the correction's own displacement (τ = 0.2 s later).

    Then Σ y_f·y_c / Σ y_c² = share, so the adapter's estimate is g* = g · (1 − share)."""
    n = int(seconds / T)
    u1 = 0.5 * _steering_error(n, seed)                 # the correction applied (rad)
    lag = round(0.2 / T)
    late = np.concatenate([np.zeros(lag), u1[:-lag]])
    y = share_of_correction * _delay_displacement(-late)  # the correction's displacement, + sign
    rng = np.random.default_rng(seed + 100)
    y = y + 0.0005 * rng.standard_normal(n)
    e = 0.2 * _steering_error(n, seed + 1)
    for k in range(n):
        adapt.update(k * T, 0.1 * math.sin(0.3 * k * T), float(e[k]), float(u1[k]), V, float(y[k]), True)


def _at_full_gain() -> GainAdaptation:
    adapt = GainAdaptation()
    assert adapt.restore({"g": 1.0, "phase": LATERAL, "baseline": {"duration_s": 0.0, "osc_per_min": None, "u2_rate_rms": None},
                          "pool_w": 0.0, "pool_wg": 0.0})
    return adapt


def test_with_the_lateral_error_a_correction_that_still_helps_comes_down_slowly():
    # g* ≈ 0.8 at g = 1: less would be better, but the correction removes more error than it adds.
    adapt = _at_full_gain()
    _drive_corrected(adapt, 15.5, 0.2)
    assert adapt.g_star == pytest.approx(0.8, abs=0.08)
    assert adapt.gain == pytest.approx(1.0 - FALL_STEP)
    assert "g down" in adapt.reason and "at once" not in adapt.reason
    _drive_corrected(adapt, 15.5, 0.2, seed=5)       # and on towards g* window by window
    assert adapt.gain == pytest.approx(1.0 - 2 * FALL_STEP, abs=0.02)


def test_with_the_lateral_error_a_correction_that_adds_more_error_than_it_removes_falls_at_once():
    # g* ≈ 0.3 < g/2 at g = 1: the correction now does more harm than good.
    adapt = _at_full_gain()
    _drive_corrected(adapt, 15.5, 0.7)
    assert adapt.g_star == pytest.approx(0.3, abs=0.08) and adapt.g_star < HARM_SHARE
    assert adapt.gain == pytest.approx(adapt.g_star)
    assert "at once" in adapt.reason


def test_guard_trip_cuts_g_at_once():
    adapt = GainAdaptation(AdaptationSettings(step=1.0))
    _drive(adapt, 16.0, 1.0)
    g = adapt.gain
    assert g > 0.8
    adapt.on_unstable()
    assert adapt.gain == pytest.approx(g * UNSTABLE_BACKOFF) and adapt.reason == "unstable"
    adapt.on_unstable()
    adapt.on_unstable()
    assert adapt.gain == 0.0 or adapt.gain >= G_MIN


def test_state_round_trip_through_json_and_bad_state_is_refused():
    adapt = GainAdaptation(AdaptationSettings(step=1.0))
    _drive(adapt, 31.0, 0.8)
    state = json.loads(json.dumps(adapt.state()))
    fresh = GainAdaptation()
    assert fresh.restore(state)
    assert fresh.gain == pytest.approx(adapt.gain) and fresh.phase == adapt.phase
    assert fresh.g_star == pytest.approx(adapt.g_star)
    for bad in ({}, {"g": 2.0, **{k: v for k, v in state.items() if k != "g"}}, {**state, "phase": "x"},
                {**state, "baseline": None}):
        other = GainAdaptation()
        assert not other.restore(bad)
        assert other.gain == 0.0


def test_disabled_adaptation_is_a_fixed_full_gain():
    adapt = GainAdaptation(AdaptationSettings(enabled=False))
    assert adapt.phase == OFF and adapt.gain == 1.0
    _drive(adapt, 40.0, -1.0)
    assert adapt.gain == 1.0
    assert not adapt.restore({"g": 0.0})


@pytest.mark.parametrize("kwargs, key", [({"initial_gain": 1.5}, "initial_gain"), ({"step": 0.0}, "step"),
                                         ({"window_s": 0.0}, "window_s"),
                                         ({"osc_try_per_min": math.nan}, "osc_try_per_min")])
def test_settings_reject_bad_values(kwargs, key):
    with pytest.raises(ValueError, match=f"adaptation.{key}"):
        AdaptationSettings(**kwargs)


def test_supervisor_passes_the_guard_reason_and_the_adapted_gain():
    sup = LoopSupervisor(GainAdaptation(), StabilityGuard(max_correction_rad=math.radians(60)))
    obs = GridObservation()
    assert sup.gain == 0.0
    said = None
    for k in range(200):                       # a growing 1 Hz oscillation while u1 is applied
        t = k * T
        x = math.radians(6.0) * math.exp(math.log(1.4) / 0.5 * t) * math.sin(2 * math.pi * t)
        obs.t, obs.u2, obs.angle, obs.yaw_rate_desired = t, x, x, 0.0
        obs.speed, obs.error, obs.u1_applied, obs.u1_before_g = V, 0.0, 0.01, 0.02
        obs.reason = ""
        said = sup.observe(obs) or said
    assert said == "unstable" and sup.reason == "unstable"
    status = sup.status()
    assert status["guard"]["latched"] and status["guard"]["cause"]
    json.dumps(status)


def test_supervisor_state_survives_a_restart_through_json():
    sup = LoopSupervisor(GainAdaptation(AdaptationSettings(step=1.0)), StabilityGuard())
    _drive(sup.adaptation, 31.0, 0.8)
    sup.guard.baseline_reversals = 7
    saved = json.loads(json.dumps(sup.state()))
    fresh = LoopSupervisor(GainAdaptation(), StabilityGuard())
    assert fresh.gain == 0.0
    assert fresh.restore(saved)
    assert fresh.gain == pytest.approx(sup.adaptation.gain) and fresh.gain > 0.5
    assert fresh.guard.baseline_reversals == 7
    assert not LoopSupervisor().restore({"gain": {"g": "x"}})
    assert not LoopSupervisor().restore([])  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------- config

def test_config_sections_load_with_defaults_and_reject_bad_keys(tmp_path):
    from dbw_gateway.config import load_config
    from dbw_gateway.errors import UserError
    from tests.support_config import config_data, write_config

    data = config_data(None)
    data.pop("adaptation", None)
    cfg = load_config(write_config(tmp_path / "a.yaml", data), validate_model=False)
    assert cfg.adaptation == AdaptationSettings() and cfg.adaptation.initial_gain == 0.0
    data["adaptation"] = {"enabled": True, "step": 0.25, "window_s": 20}
    data["guard"] = {"calm_time_s": 3}
    cfg = load_config(write_config(tmp_path / "b.yaml", data), validate_model=False)
    assert cfg.adaptation.step == 0.25 and cfg.adaptation.window_s == 20.0
    assert cfg.guard.calm_time_s == 3.0 and cfg.guard.enabled
    for section, bad, key in (("adaptation", {"step": 2.0}, "adaptation.step"),
                              ("adaptation", {"stepp": 0.5}, "adaptation.stepp"),
                              ("guard", {"calm_time_s": 0}, "guard.calm_time_s"),
                              ("guard", {"enabled": "yes"}, "guard.enabled")):
        data2 = {**data, section: bad}
        with pytest.raises(UserError, match=key.replace(".", r"\.")):
            load_config(write_config(tmp_path / "c.yaml", data2), validate_model=False)
