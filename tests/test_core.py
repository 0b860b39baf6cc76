"""GatewayCore: the per-cycle step fed with role values, with real ONNX models built in the test."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from dbw_gateway.compensator import PiPdCompensator
from dbw_gateway.core import REASONS, GatewayCore
from dbw_gateway.errors import UserError
from dbw_gateway.model_meta import feature_roles
from dbw_gateway.predictor import load_predictor
from dbw_gateway.safety import SafetyLimits
from dbw_gateway.telemetry.schema import CYCLE_FIELDS
from tests.onnx_models import linear_model, make_metadata

DEG = math.pi / 180.0
T = 0.05
L = 2.85
RATIO = 14.8
KP = 0.5
W0 = 2 * DEG
ROLES = ("command_in", "command_out", "measured_angle", "speed", "torque", "override", "ecu_enabled",
         "yaw_rate")

LIMITS = SafetyLimits(max_correction_rad=60 * DEG, max_correction_rate_rad_s=400 * DEG,
                      max_command_rad=470 * DEG, max_lateral_accel_m_s2=5.0, staleness_s=0.1)


def error_model(tmp_path: Path, bias: float = 0.0, taps: int = 2, speed_range=(0.0, 40.0)):
    """ê = current error u2 − θ (+ bias): coefficient 1 on the newest error_in tap."""
    meta = make_metadata(features=("error_in", "speed"), taps=taps,
                         input_min=(-1.0, speed_range[0]), input_max=(1.0, speed_range[1]))
    coefficients = [1.0, 0.0] + [0.0, 0.0] * (taps - 1)
    path = linear_model(tmp_path / f"err_{bias}_{taps}.onnx", meta, coefficients, bias=bias)
    return load_predictor(path)[0]


def feature_model(tmp_path: Path, feature: str, roles_range=(-100.0, 100.0)):
    """ê = the value of one feature (taps 1): checks what the core samples."""
    meta = make_metadata(features=(feature,), taps=1, input_min=(roles_range[0],), input_max=(roles_range[1],))
    return load_predictor(linear_model(tmp_path / f"{feature}.onnx", meta, [1.0]))[0]


def make_core(predictor, roles=ROLES, ki=0.0, kd=0.0, limits=LIMITS, **kwargs) -> GatewayCore:
    return GatewayCore(roles=roles, predictor=predictor, compensator=PiPdCompensator(KP, ki, kd, T, W0),
                       limits=limits, period_s=T, wheelbase_m=L, steer_ratio=RATIO, **kwargs)


def report(core: GatewayCore, now: float, angle=0.0, speed=2.0, override=0.0, ecu=1.0, torque=0.3, yaw=0.0):
    core.on_report({"measured_angle": angle, "speed": speed, "torque": torque, "override": override,
                    "ecu_enabled": ecu}, now)
    core.on_report({"yaw_rate": yaw}, now)


def cycle(core: GatewayCore, k: int, u2: float, enabled: bool = True, **report_kwargs):
    now = k * T
    report(core, now, **report_kwargs)
    return core.on_command(u2, enabled, now)


def warm(core: GatewayCore, u2: float = 0.05, cycles: int = 4, **report_kwargs):
    return [cycle(core, k, u2, **report_kwargs) for k in range(cycles)]


def assert_passthrough(result, reason: str, u2: float):
    assert result.send is True
    assert result.u == u2 and result.u1 == 0.0
    assert result.mode == "passthrough" and result.reason == reason
    assert result.record["u"] == u2 and result.record["reason"] == reason


# --------------------------------------------------------------------------- compensated cycle


def test_warm_up_then_compensate(tmp_path):
    core = make_core(error_model(tmp_path, taps=3))
    results = warm(core, u2=0.05, cycles=5, angle=0.01)
    assert [r.reason for r in results] == ["warming_up", "warming_up", "", "", ""]
    r = results[-1]
    # ê = u2 − θ = 0.04; PI with ki = 0: u1 = kp·ê = 0.02
    assert r.e_hat == pytest.approx(0.04, abs=1e-6)
    assert r.u1 == pytest.approx(0.02, abs=1e-6) and r.u == pytest.approx(0.07, abs=1e-6)
    assert r.mode == "PI" and r.send
    assert core.counters["warming_up"] == 2 and core.counters["compensated"] == 3
    assert core.counters["cycles"] == 5
    assert core.compensator.mode == "PI"


def test_record_has_the_documented_fields(tmp_path):
    core = make_core(error_model(tmp_path))
    r = warm(core, u2=0.05, angle=0.01, speed=3.0, torque=0.7)[-1]
    assert set(r.record) == set(CYCLE_FIELDS) - {"v", "seq", "session"}
    rec = r.record
    assert rec["t"] == 3 * T and rec["u2"] == 0.05 and rec["angle"] == 0.01
    assert rec["torque"] == 0.7 and rec["speed"] == 3.0
    assert rec["mode"] == "PI" and rec["reason"] == ""
    assert rec["e_hat"] == pytest.approx(0.04, abs=1e-6) and rec["u1"] == r.u1 and rec["u"] == r.u
    assert rec["yaw_rate_desired"] == pytest.approx(3.0 * math.tan(0.05 / RATIO) / L)
    assert rec["latency_s"] >= 0.0


def test_warming_up_record_has_null_e_hat(tmp_path):
    core = make_core(error_model(tmp_path))
    r = cycle(core, 0, 0.05)
    assert r.reason == "warming_up" and math.isnan(r.e_hat) and r.record["e_hat"] is None


def test_latency_is_the_compute_time_from_the_timer(tmp_path):
    ticks = iter([10.0, 10.25])
    core = make_core(None, timer=lambda: next(ticks))
    r = cycle(core, 0, 0.1)
    assert r.record["latency_s"] == 0.25


def test_pi_with_integral_through_the_core(tmp_path):
    core = make_core(error_model(tmp_path), ki=2.0)
    results = warm(core, u2=0.05, cycles=4, angle=0.01)
    # compensated from cycle 1: ê = 0.04 each cycle, I = 0.002, 0.004, 0.006; u1 = 0.02 + 2·I
    assert [r.u1 for r in results[1:]] == pytest.approx([0.024, 0.028, 0.032], abs=1e-6)


def test_desired_yaw_rate_selects_pd_in_a_curve(tmp_path):
    core = make_core(error_model(tmp_path), kd=0.1)
    u2 = 0.5                                   # γ_d = 2·tan(0.5/14.8)/2.85 = 0.0237 rad/s < w0 = 0.0349
    r = warm(core, u2=u2, cycles=3, angle=u2 - 0.02)[-1]
    assert r.mode == "PI"
    core2 = make_core(error_model(tmp_path), kd=0.1)
    r2 = warm(core2, u2=u2, cycles=3, angle=u2 - 0.02, speed=4.0)[-1]     # γ_d = 0.0474 > w0
    assert r2.mode == "PD"
    assert r2.record["yaw_rate_desired"] == pytest.approx(4.0 * math.tan(u2 / RATIO) / L)


def test_desired_yaw_rate_role_overrides_the_bicycle_model(tmp_path):
    core = make_core(error_model(tmp_path), roles=ROLES + ("desired_yaw_rate",))
    for k in range(3):
        core.on_report({"desired_yaw_rate": 0.3}, k * T)
        r = cycle(core, k, 0.05)
    assert r.mode == "PD" and r.record["yaw_rate_desired"] == 0.3


def test_desired_yaw_rate_carried_by_the_command_frame(tmp_path):
    core = make_core(error_model(tmp_path), roles=ROLES + ("desired_yaw_rate",))
    for k in range(3):
        report(core, k * T)
        r = core.on_command(0.05, True, k * T, reports={"desired_yaw_rate": -0.2})
    assert r.mode == "PD" and r.record["yaw_rate_desired"] == -0.2


# --------------------------------------------------------------------------- feature sampling


@pytest.mark.parametrize("feature,expected", [
    ("command_in", 0.2),
    ("measured_angle", 0.15),
    ("error_in", 0.2 - 0.15),
    ("speed", 6.0),
    ("torque", 0.3),
    ("yaw_rate", 0.05),
    ("turning_radius_inv", 0.05 / 6.0),
    ("desired_yaw_rate", 6.0 * math.tan(0.2 / RATIO) / L),
])
def test_each_feature_is_sampled_in_si(tmp_path, feature, expected):
    core = make_core(feature_model(tmp_path, feature))
    r = cycle(core, 0, 0.2, angle=0.15, speed=6.0, yaw=0.05)
    assert r.e_hat == pytest.approx(expected, rel=1e-6)


def test_turning_radius_is_zero_at_a_crawl(tmp_path):
    core = make_core(feature_model(tmp_path, "turning_radius_inv"))
    r = cycle(core, 0, 0.2, speed=0.49, yaw=0.05)
    assert r.e_hat == 0.0


def test_command_out_prev_is_the_last_sent_command(tmp_path):
    core = make_core(feature_model(tmp_path, "command_out_prev"))
    first = cycle(core, 0, 0.01)             # nothing sent before: u2 itself
    assert first.e_hat == pytest.approx(0.01)
    second = cycle(core, 1, 0.02)
    assert second.e_hat == pytest.approx(first.u, rel=1e-6)
    third = cycle(core, 2, 0.03)
    assert third.e_hat == pytest.approx(second.u, rel=1e-6)


def test_feature_roles_helper():
    assert feature_roles(["command_in", "torque", "turning_radius_inv"]) == {"torque", "yaw_rate"}


def test_model_needing_an_unmapped_role_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match=r"roles\.accel_lat"):
        make_core(feature_model(tmp_path, "accel_lat"))
    with pytest.raises(UserError, match=r"roles\.yaw_rate"):
        make_core(feature_model(tmp_path, "turning_radius_inv"), roles=ROLES[:-1])


def test_missing_required_role_and_period_mismatch(tmp_path):
    with pytest.raises(UserError, match=r"roles\.speed"):
        make_core(None, roles=("command_in", "command_out", "measured_angle"))
    with pytest.raises(UserError, match="period_s"):
        GatewayCore(roles=ROLES, predictor=error_model(tmp_path), compensator=PiPdCompensator(KP, 0, 0, 0.02, W0),
                    limits=LIMITS, period_s=0.02, wheelbase_m=L, steer_ratio=RATIO)


# --------------------------------------------------------------------------- fail-safe paths


def test_no_model_is_passthrough(tmp_path):
    core = make_core(None)
    r = cycle(core, 0, 0.1)
    assert_passthrough(r, "no_model", 0.1)
    assert core.model_id is None and core.counters["no_model"] == 1


def test_disabled_is_passthrough_and_still_predicts(tmp_path):
    core = make_core(error_model(tmp_path), mode="off")
    results = warm(core, u2=0.05, angle=0.01)
    assert_passthrough(results[-1], "disabled", 0.05)
    assert results[-1].e_hat == pytest.approx(0.04, abs=1e-6)      # telemetry still shows ê
    core.set_mode("on")
    r = cycle(core, 4, 0.05, angle=0.01)
    assert r.reason == "" and r.u1 == pytest.approx(0.02, abs=1e-6)


@pytest.mark.parametrize("kwargs,enabled,reason", [
    (dict(override=1.0), True, "override"),
    (dict(ecu=0.0), True, "ecu_disengaged"),
    ({}, False, "not_enabled"),
])
def test_vehicle_state_passthrough(tmp_path, kwargs, enabled, reason):
    core = make_core(error_model(tmp_path))
    warm(core, u2=0.05, angle=0.01)
    assert core.compensator.mode == "PI"
    r = cycle(core, 4, 0.05, enabled=enabled, angle=0.01, **kwargs)
    assert_passthrough(r, reason, 0.05)
    assert core.compensator.mode is None                 # reset
    assert core.gate.output.u1_prev == 0.0
    assert core.counters[reason] == 1


def test_stale_reports_passthrough_and_warm_up_again(tmp_path):
    core = make_core(error_model(tmp_path))
    warm(core, u2=0.05, angle=0.01)
    # no report for 0.1 s + a bit: stale (the last report is at 3T)
    now = 3 * T + LIMITS.staleness_s + 1e-6
    r = core.on_command(0.05, True, now)
    assert_passthrough(r, "stale_reports", 0.05)
    assert not core.buffer.ready
    # exactly at the staleness limit is still fresh
    core2 = make_core(error_model(tmp_path))
    warm(core2, u2=0.05, angle=0.01)
    assert core2.on_command(0.05, True, 3 * T + LIMITS.staleness_s).reason == ""
    # after fresh reports: warming up before compensating again
    report(core, now, angle=0.01)
    assert core.on_command(0.05, True, now).reason == "warming_up"


def test_a_stale_role_used_by_the_model_counts(tmp_path):
    core = make_core(feature_model(tmp_path, "yaw_rate"))
    reasons = []
    for k in range(4):
        core.on_report({"measured_angle": 0.0, "speed": 2.0, "override": 0.0, "ecu_enabled": 1.0}, k * T)
        if k == 0:
            core.on_report({"yaw_rate": 0.01}, 0.0)
        reasons.append(core.on_command(0.05, True, k * T).reason)
    assert reasons == ["", "", "", "stale_reports"]     # yaw_rate last seen 0.15 s ago at k = 3


def test_reports_never_received_are_stale(tmp_path):
    core = make_core(None)
    r = core.on_command(0.1, True, 0.0)
    assert_passthrough(r, "stale_reports", 0.1)
    assert r.record["angle"] is None and r.record["speed"] is None


def test_out_of_range_until_the_sample_has_left_the_delay_line(tmp_path):
    core = make_core(error_model(tmp_path, taps=3, speed_range=(0.0, 10.0)))   # speed ≤ 11 with margin
    warm(core, u2=0.05, cycles=3, angle=0.01)
    r = cycle(core, 3, 0.05, angle=0.01, speed=11.5)
    assert_passthrough(r, "out_of_range", 0.05)
    assert math.isnan(r.e_hat)
    reasons = [cycle(core, k, 0.05, angle=0.01).reason for k in range(4, 7)]
    assert reasons == ["out_of_range", "out_of_range", ""]      # 3 taps later the line is clean


def test_non_finite_prediction(tmp_path):
    core = make_core(error_model(tmp_path, bias=math.nan))
    r = warm(core)[-1]
    assert_passthrough(r, "non_finite", 0.05)
    assert r.record["e_hat"] is None


def test_implausible_prediction(tmp_path):
    core = make_core(error_model(tmp_path, bias=2.0))
    r = warm(core)[-1]
    assert_passthrough(r, "implausible", 0.05)
    assert r.e_hat == pytest.approx(2.05, abs=1e-6)


def wrong_sign_model(tmp_path: Path):
    """ê = −(u2 − θ): a model worse than none (its correction makes the error larger)."""
    meta = make_metadata(features=("error_in", "speed"), taps=2, input_min=(-1.0, 0.0), input_max=(1.0, 40.0))
    return load_predictor(linear_model(tmp_path / "wrong_sign.onnx", meta, [-1.0, 0.0, 0.0, 0.0]))[0]


def test_residual_high_when_the_model_is_worse_than_none(tmp_path):
    # u2 − θ = 0.2 stays (no plant here). Compensating: ê = −0.2, u1 = −0.1, expected error
    # ê − u1 = −0.1, realised 0.2: residual 0.3 against an uncompensated error of 0.1 → high.
    # In pass-through the residual is 0.2 − (−0.2) = 0.4 against 0.2: stays high.
    core = make_core(wrong_sign_model(tmp_path))
    results = [cycle(core, k, 0.25, angle=0.05) for k in range(45)]
    reasons = [r.reason for r in results]
    assert reasons[0] == "warming_up" and reasons[1] == ""
    assert reasons[-1] == "residual_high"
    assert_passthrough(results[-1], "residual_high", 0.25)
    assert core.residual_rms == pytest.approx(0.4, abs=1e-6)


def test_a_model_that_misses_a_large_error_by_less_than_the_error_keeps_compensating(tmp_path):
    # ê = 0.5 + (u2 − θ) with u2 − θ = 0: the residual (0.25 compensating) is above the absolute
    # limit but no larger than the error the model predicts (u1 = 0.25): the correction is kept
    core = make_core(error_model(tmp_path, bias=0.5))
    results = [cycle(core, k, 0.05, angle=0.05) for k in range(30)]
    assert results[-1].reason == "" and core.residual_rms == pytest.approx(0.25, abs=1e-6)


def test_safety_drops_a_correction_beyond_the_lateral_limit(tmp_path):
    core = make_core(error_model(tmp_path))
    speed = 20.0
    limit = RATIO * math.atan(5.0 * L / (speed + 1.0) ** 2)        # about 0.48 rad of steering wheel
    u2 = limit + 0.01                                             # the planner already asks for more
    results = warm(core, u2=u2, angle=u2 - 0.05, speed=speed)
    assert_passthrough(results[-1], "safety", u2)
    assert core.counters["safety"] == 3


def test_bad_command_sends_nothing(tmp_path):
    core = make_core(error_model(tmp_path))
    warm(core)
    r = cycle(core, 4, math.nan)
    assert r.send is False and r.reason == "bad_command"
    assert core.counters["bad_command"] == 1
    assert core.compensator.mode is None


def test_priority_of_reasons(tmp_path):
    core = make_core(None, mode="off")
    assert cycle(core, 0, 0.1, override=1.0, ecu=0.0, enabled=False).reason == "override"
    assert cycle(core, 1, 0.1, ecu=0.0, enabled=False).reason == "ecu_disengaged"
    assert cycle(core, 2, 0.1, enabled=False).reason == "not_enabled"
    assert cycle(core, 3, 0.1).reason == "disabled"
    core.set_mode("on")
    assert cycle(core, 4, 0.1).reason == "no_model"
    assert set(core.counters) == {"cycles", "compensated", *REASONS}
    # stale reports come first: an override and a disengaged ECU last seen too long ago say nothing now
    stale = make_core(None, mode="off")
    report(stale, 0.0, override=1.0, ecu=0.0)
    assert stale.on_command(0.1, False, LIMITS.staleness_s + 1e-6).reason == "stale_reports"
    # the model's reasons, in order: warming_up, out_of_range, non_finite (a NaN-output model whose
    # speed input leaves its range during the warm-up)
    nan_model = make_core(error_model(tmp_path, bias=math.nan, taps=2, speed_range=(0.0, 10.0)))
    reasons = [cycle(nan_model, k, 0.05, speed=v).reason for k, v in enumerate((11.5, 11.5, 2.0, 2.0))]
    assert reasons == ["warming_up", "out_of_range", "out_of_range", "non_finite"]
    # the vehicle state and the switches come before any of the model's reasons
    assert cycle(nan_model, 4, 0.05, override=1.0).reason == "override"
    nan_model.set_mode("off")
    assert cycle(nan_model, 5, 0.05).reason == "disabled"
    # implausible before residual_high: the residual monitor judges this model bad all along
    implausible = make_core(error_model(tmp_path, bias=2.0))
    reasons = [cycle(implausible, k, 0.05).reason for k in range(45)]
    assert reasons[0] == "warming_up" and set(reasons[1:]) == {"implausible"}
    assert implausible.gate.residual.high


def test_correction_ramps_in_after_a_passthrough(tmp_path):
    limits = SafetyLimits(max_correction_rad=1.0, max_correction_rate_rad_s=0.2, max_command_rad=8.0,
                          max_lateral_accel_m_s2=5.0, staleness_s=0.1)            # 0.01 rad per cycle
    core = make_core(error_model(tmp_path), limits=limits)
    results = warm(core, u2=0.1, cycles=5, angle=0.0)     # ê = 0.1, u1 wanted 0.05
    assert [r.u1 for r in results[1:]] == pytest.approx([0.01, 0.02, 0.03, 0.04])
    cycle(core, 5, 0.1, override=1.0)
    r = cycle(core, 6, 0.1)
    assert r.u1 == pytest.approx(0.01)


def test_set_predictor_swaps_the_model(tmp_path):
    core = make_core(error_model(tmp_path))
    warm(core)
    old_id = core.model_id
    core.set_predictor(error_model(tmp_path, bias=0.01))
    assert core.model_id != old_id and not core.buffer.ready
    assert cycle(core, 4, 0.05).reason == "warming_up"
    core.set_predictor(None)
    assert cycle(core, 5, 0.05).reason == "no_model"


def test_unknown_roles_in_reports_are_ignored(tmp_path):
    core = make_core(None)
    core.on_report({"not_a_role": 1.0, "speed": 2.0}, 0.0)
    assert core._values[core._index["speed"]] == 2.0


def test_residual_limit_is_configurable(tmp_path):
    # the wrong-sign model's 0.3 rad residual is tolerated with a 0.5 rad absolute limit
    core = make_core(wrong_sign_model(tmp_path), residual_limit_rad=0.5)
    results = [cycle(core, k, 0.25, angle=0.05) for k in range(30)]
    assert results[-1].reason == "" and core.residual_rms == pytest.approx(0.3, abs=1e-6)


# --------------------------------------------------------------------------- properties

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_step = st.fixed_dictionaries({
    "u2": st.one_of(st.floats(-8.0, 8.0, allow_nan=False), st.just(math.nan)),
    "angle": st.floats(-8.0, 8.0, allow_nan=False),
    "speed": st.floats(0.0, 45.0, allow_nan=False),
    "override": st.sampled_from([0.0, 0.0, 0.0, 1.0]),
    "ecu": st.sampled_from([1.0, 1.0, 1.0, 0.0]),
    "enabled": st.sampled_from([True, True, True, False]),
    "report": st.sampled_from([True, True, True, True, False]),     # a missed report
    "dt": st.sampled_from([T, T, T, 0.5 * T, 2 * T, 4 * T]),
})


@pytest.fixture(scope="module")
def property_model(tmp_path_factory):
    return error_model(tmp_path_factory.mktemp("prop"), taps=3, speed_range=(0.0, 30.0))


@settings(max_examples=150, deadline=None)
@given(steps=st.lists(_step, min_size=1, max_size=40), kd=st.sampled_from([0.0, 0.1]))
def test_property_core_never_exceeds_the_bounds(property_model, steps, kd):
    core = make_core(property_model, ki=2.0, kd=kd)
    now = 0.0
    prev_u1 = 0.0
    for s in steps:
        now += s["dt"]
        if s["report"]:
            report(core, now, angle=s["angle"], speed=s["speed"], override=s["override"], ecu=s["ecu"])
        r = core.on_command(s["u2"], s["enabled"], now)
        if not math.isfinite(s["u2"]):
            assert r.send is False and r.reason == "bad_command"
            prev_u1 = 0.0
            continue
        assert r.send is True and math.isfinite(r.u)
        assert abs(r.u - s["u2"]) <= LIMITS.max_correction_rad + 1e-12
        assert abs(r.u) <= max(LIMITS.max_command_rad, abs(s["u2"])) + 1e-12
        assert abs(r.u1 - prev_u1) <= LIMITS.max_correction_rate_rad_s * T + 1e-12 or r.u1 == 0.0 \
            or abs(r.u1) < abs(prev_u1)
        if r.reason:
            assert r.mode == "passthrough" and r.u == s["u2"] and r.u1 == 0.0
            assert core.compensator.mode is None
        else:
            assert r.mode in ("PI", "PD") and r.u == pytest.approx(s["u2"] + r.u1, abs=1e-12)
        if s["override"] and s["report"]:
            assert r.reason in ("override", "stale_reports")
        prev_u1 = r.u1
    assert core.counters["cycles"] == len(steps)
    assert sum(core.counters[k] for k in REASONS) + core.counters["compensated"] == len(steps)


def test_limiter_counters_are_exposed(tmp_path):
    limits = SafetyLimits(max_correction_rad=0.01, max_correction_rate_rad_s=400 * DEG,
                          max_command_rad=8.0, max_lateral_accel_m_s2=5.0, staleness_s=0.1)
    core = make_core(error_model(tmp_path), limits=limits)
    warm(core, u2=0.1, cycles=3, angle=0.0)                 # u1 wanted 0.05 > 0.01
    assert core.limiter_counters["limited_size"] == 2


# --------------------------------------------------------------------------- speed gain schedule


@pytest.mark.parametrize(("speed", "factor"), [(0.0, 0.0), (4.0, 0.0), (5.0, 0.25), (6.0, 0.5), (8.0, 1.0),
                                               (20.0, 1.0)])
def test_gain_schedule_fades_the_correction_in_with_speed(tmp_path, speed, factor):
    # schedule 4 → 8 m/s; ê = u2 − θ = 0.04, kp = 0.5: full u1 = 0.02
    core = make_core(error_model(tmp_path, taps=3), gain_schedule_m_s=(4.0, 8.0))
    r = warm(core, u2=0.05, cycles=5, angle=0.01, speed=speed)[-1]
    assert core.gain_factor(speed) == pytest.approx(factor)
    assert r.reason == "" and r.mode == "PI"
    assert r.u1 == pytest.approx(0.02 * factor, abs=1e-6)
    assert r.u == pytest.approx(0.05 + 0.02 * factor, abs=1e-6)


def test_no_gain_schedule_is_full_gain_at_a_crawl(tmp_path):
    core = make_core(error_model(tmp_path, taps=3))
    r = warm(core, u2=0.05, cycles=5, angle=0.01, speed=0.5)[-1]
    assert r.u1 == pytest.approx(0.02, abs=1e-6)


@pytest.mark.parametrize(("speed", "factor"), [(3.0, 0.0), (6.0, 0.5), (10.0, 1.0), (13.0, 0.5), (16.0, 0.0),
                                               (30.0, 0.0)])
def test_four_point_gain_schedule_fades_in_and_out(tmp_path, speed, factor):
    core = make_core(error_model(tmp_path, taps=3), gain_schedule_m_s=(4.0, 8.0, 12.0, 14.0))
    assert core.gain_factor(speed) == pytest.approx(factor)


@pytest.mark.parametrize("schedule", [(8.0, 4.0), (1.0, 2.0, 2.0, 3.0), (1.0, 2.0, 3.0), (-1.0, 2.0)])
def test_gain_schedule_must_be_increasing_speeds(tmp_path, schedule):
    with pytest.raises(ValueError):
        make_core(error_model(tmp_path), gain_schedule_m_s=schedule)


# --------------------------------------------------------------------------- speed-change gain schedule


def test_accel_schedule_fades_the_correction_out_while_the_speed_changes(tmp_path):
    # band 1 → 2 m/s² of |dv/dt|; ê = u2 − θ = 0.04, kp = 0.5: full u1 = 0.02
    core = make_core(error_model(tmp_path, taps=3), gain_schedule_accel_m_s2=(1.0, 2.0))
    steady = warm(core, u2=0.05, cycles=5, angle=0.01, speed=10.0)
    assert steady[-1].u1 == pytest.approx(0.02, abs=1e-6)
    assert steady[-1].record["gain"] == 1.0 and steady[-1].record["accel"] == pytest.approx(0.0)
    # braking at 1.5 m/s²: once the 0.2 s window holds only braking samples, half the correction
    braking = [cycle(core, k, 0.05, angle=0.01, speed=10.0 - 1.5 * T * (k - 4)) for k in range(5, 12)]
    last = braking[-1]
    assert last.record["accel"] == pytest.approx(-1.5)
    assert last.record["gain"] == pytest.approx(0.5)
    assert last.reason == "" and last.u1 == pytest.approx(0.01, abs=1e-6)
    # hard acceleration at 3 m/s²: no correction, but still compensating mode (not a pass-through)
    hard = [cycle(core, k, 0.05, angle=0.01, speed=8.95 + 3.0 * T * (k - 11)) for k in range(12, 20)]
    assert hard[-1].record["gain"] == 0.0 and hard[-1].u1 == 0.0 and hard[-1].reason == ""


def test_unknown_accel_after_stale_reports_means_no_correction(tmp_path):
    core = make_core(error_model(tmp_path, taps=2), gain_schedule_accel_m_s2=(1.0, 2.0))
    warm(core, u2=0.05, cycles=5, angle=0.01, speed=10.0)
    stale = core.on_command(0.05, True, 5 * T + 0.5)            # no report for 0.5 s
    assert stale.reason == "stale_reports" and stale.record["accel"] is None
    # fresh reports again: the model warms up (2 taps) while dv/dt is still unknown for one cycle
    first = [cycle(core, k, 0.05, angle=0.01, speed=10.0) for k in range(20, 24)]
    assert [r.record["accel"] is None for r in first] == [True, True, False, False]
    assert all(r.u1 == 0.0 for r in first[:2])
    assert first[-1].u1 == pytest.approx(0.02, abs=1e-6)
