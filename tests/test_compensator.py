"""Eq. (5) against hand-computed sequences (the numbers are worked out by hand in the comments)."""

from __future__ import annotations

import math

import pytest

from dbw_gateway.compensator import PiPdCompensator

KP, KI, KD, T = 0.5, 2.0, 0.1, 0.05
W0 = math.radians(2.0)          # 0.0349 rad/s
STRAIGHT = 0.0                  # |γ| < w0 → PI
CURVE = 0.2                     # |γ| > w0 → PD


def make(transfer_time_s: float = 0.2) -> PiPdCompensator:
    return PiPdCompensator(KP, KI, KD, T, W0, transfer_time_s=transfer_time_s)


def run(comp: PiPdCompensator, steps: list[tuple[float, float]]) -> list[tuple[float, str]]:
    return [comp.step(e, g) for e, g in steps]


def assert_sequence(got: list[tuple[float, str]], want: list[tuple[float, str]]) -> None:
    assert [m for _, m in got] == [m for _, m in want]
    for k, ((u, _), (w, _)) in enumerate(zip(got, want, strict=True)):
        assert u == pytest.approx(w, abs=1e-12), f"sample {k}: u1 = {u}, expected {w}"


def test_pi_branch_integrates_t_times_e():
    # I(k) = I(k-1) + T·e(k); u1 = kp·e + ki·I
    # e = 0.1: I = 0.005, u1 = 0.05 + 0.010 = 0.060
    # e = 0.2: I = 0.015, u1 = 0.10 + 0.030 = 0.130
    # e = 0.2: I = 0.025, u1 = 0.10 + 0.050 = 0.150
    # e = 0.0: I = 0.025, u1 = 0.00 + 0.050 = 0.050  (touching zero is not a crossing)
    # e = 0.1: I = 0.030, u1 = 0.05 + 0.060 = 0.110
    comp = make()
    got = run(comp, [(0.1, STRAIGHT), (0.2, STRAIGHT), (0.2, STRAIGHT), (0.0, STRAIGHT), (0.1, STRAIGHT)])
    assert_sequence(got, [(0.06, "PI"), (0.13, "PI"), (0.15, "PI"), (0.05, "PI"), (0.11, "PI")])
    assert comp.integral == pytest.approx(0.030, abs=1e-15)


def test_pi_integrator_resets_when_e_hat_crosses_zero():
    # e = 0.1, 0.2, 0.2 as above (I = 0.025), then the sign changes:
    # e = -0.1: crossing → I = 0 + T·(-0.1) = -0.005, u1 = -0.05 - 0.010 = -0.060
    # e = -0.1: I = -0.010, u1 = -0.05 - 0.020 = -0.070
    # e =  0.0: no crossing (zero), I = -0.010, u1 = -0.020
    # e = +0.2: crossing w.r.t. the last non-zero sample (-0.1) → I = 0.010, u1 = 0.10 + 0.02 = 0.120
    comp = make()
    got = run(comp, [(0.1, STRAIGHT), (0.2, STRAIGHT), (0.2, STRAIGHT), (-0.1, STRAIGHT), (-0.1, STRAIGHT),
                     (0.0, STRAIGHT), (0.2, STRAIGHT)])
    assert_sequence(got, [(0.06, "PI"), (0.13, "PI"), (0.15, "PI"), (-0.06, "PI"), (-0.07, "PI"),
                          (-0.02, "PI"), (0.12, "PI")])


def test_without_reset_the_integrator_would_have_carried_over():
    # The same crossing with ki = 0 shows the proportional part alone: the reset only touches I.
    comp = PiPdCompensator(KP, 0.0, KD, T, W0)
    got = run(comp, [(0.2, STRAIGHT), (-0.1, STRAIGHT)])
    assert_sequence(got, [(0.1, "PI"), (-0.05, "PI")])


def test_pd_branch_difference_over_t():
    # u1 = kp·e + kd·(e(k) - e(k-1))/T, first sample after reset: difference 0 (no kick)
    # e = 0.1: u1 = 0.05 + 0 = 0.05
    # e = 0.2: u1 = 0.10 + 0.1·0.1/0.05 = 0.10 + 0.2 = 0.30
    # e = 0.2: u1 = 0.10 + 0 = 0.10
    # e = -0.1: u1 = -0.05 + 0.1·(-0.3)/0.05 = -0.05 - 0.6 = -0.65 (no reset in PD)
    comp = make()
    got = run(comp, [(0.1, CURVE), (0.2, CURVE), (0.2, CURVE), (-0.1, -CURVE)])
    assert_sequence(got, [(0.05, "PD"), (0.30, "PD"), (0.10, "PD"), (-0.65, "PD")])


def test_switch_pi_to_pd_is_bumpless_and_the_offset_ramps_out():
    # PI: e = 0.1, 0.2, 0.2 → u1 = 0.06, 0.13, 0.15; I = 0.025
    # switch at e = 0.3 (curve): PI would give 0.15 + 2·(0.025 + 0.015) = 0.23;
    #   PD from fresh state gives 0.15 + 0.1·(0.3-0.2)/0.05 = 0.35; offset b = 0.23 - 0.35 = -0.12
    #   u1 = 0.23 (no step caused by the switch)
    # then PD raw = 0.15 each sample (e constant), offset ramps over N = 0.2/0.05 = 4 samples:
    #   0.15 - 0.09 = 0.06, 0.15 - 0.06 = 0.09, 0.15 - 0.03 = 0.12, 0.15
    comp = make()
    got = run(comp, [(0.1, STRAIGHT), (0.2, STRAIGHT), (0.2, STRAIGHT), (0.3, CURVE), (0.3, CURVE),
                     (0.3, CURVE), (0.3, CURVE), (0.3, CURVE), (0.3, CURVE)])
    assert_sequence(got, [(0.06, "PI"), (0.13, "PI"), (0.15, "PI"), (0.23, "PD"), (0.06, "PD"),
                          (0.09, "PD"), (0.12, "PD"), (0.15, "PD"), (0.15, "PD")])


def test_switch_pd_to_pi_is_bumpless():
    # PD: e = 0.1 → 0.05; e = 0.2 → 0.30
    # switch at e = 0.2 (straight): PD would give 0.10 + 0 = 0.10;
    #   PI from fresh state: I = T·0.2 = 0.01, u1 = 0.10 + 0.02 = 0.12; offset b = -0.02; u1 = 0.10
    # next e = 0.2: I = 0.02, raw = 0.10 + 0.04 = 0.14, offset -0.015 → 0.125
    # next e = 0.2: I = 0.03, raw = 0.16, offset -0.010 → 0.150
    comp = make()
    got = run(comp, [(0.1, CURVE), (0.2, CURVE), (0.2, STRAIGHT), (0.2, STRAIGHT), (0.2, STRAIGHT)])
    assert_sequence(got, [(0.05, "PD"), (0.30, "PD"), (0.10, "PI"), (0.125, "PI"), (0.15, "PI")])


def test_zero_crossing_in_pi_clears_a_running_transfer_offset():
    # PD: e = 0.1 → 0.05, e = 0.2 → 0.30; switch to PI at e = 0.2 → 0.10 (b = -0.02, see above)
    # e = -0.1 (crossing): I = -0.005, offset cleared: u1 = -0.05 - 0.01 = -0.06
    comp = make()
    got = run(comp, [(0.1, CURVE), (0.2, CURVE), (0.2, STRAIGHT), (-0.1, STRAIGHT)])
    assert_sequence(got, [(0.05, "PD"), (0.30, "PD"), (0.10, "PI"), (-0.06, "PI")])
    assert comp.transfer_offset == 0.0


def test_switch_with_a_step_in_e_hat_only_shows_the_step_of_the_old_branch():
    # Bumpless means: at the switching sample u1 is what the old branch gives for the same ê.
    comp, reference = make(), make()
    for e in (0.05, 0.07, 0.09):
        comp.step(e, STRAIGHT)
        reference.step(e, STRAIGHT)
    u_switch, mode = comp.step(0.4, CURVE)
    u_stay, _ = reference.step(0.4, STRAIGHT)
    assert mode == "PD"
    assert u_switch == pytest.approx(u_stay, abs=1e-15)


def test_threshold_tie_keeps_the_current_branch():
    comp = make()
    assert comp.step(0.1, W0)[1] == "PI"         # after reset: PI
    comp.step(0.1, CURVE)
    assert comp.step(0.1, -W0)[1] == "PD"        # exactly w0 keeps PD


def test_branch_uses_absolute_yaw_rate():
    comp = make()
    assert comp.step(0.1, -CURVE)[1] == "PD"
    assert comp.step(0.1, -W0 / 2)[1] == "PI"


def test_reset_forgets_integrator_branch_and_offset():
    comp = make()
    run(comp, [(0.1, STRAIGHT), (0.2, STRAIGHT), (0.3, CURVE)])
    comp.reset()
    assert comp.integral == 0.0 and comp.mode is None and comp.transfer_offset == 0.0
    # first sample after reset: as from new (PD without derivative kick)
    assert comp.step(0.2, CURVE) == (pytest.approx(0.1, abs=1e-15), "PD")


def test_transfer_time_rounds_to_whole_samples():
    assert make(0.2).transfer_steps == 4
    assert make(0.01).transfer_steps == 1        # at least one sample
    assert make(0.125).transfer_steps == 3       # 2.5 rounds up


@pytest.mark.parametrize("kwargs", [dict(kp=-1.0), dict(ki=math.nan), dict(period_s=0.0),
                                    dict(yaw_rate_threshold_rad_s=0.0), dict(transfer_time_s=-0.1)])
def test_rejects_bad_parameters(kwargs):
    params = dict(kp=KP, ki=KI, kd=KD, period_s=T, yaw_rate_threshold_rad_s=W0)
    params.update(kwargs)
    with pytest.raises(ValueError):
        PiPdCompensator(**params)


def test_switch_back_during_a_running_transfer_ramp():
    # PI: 0.06, 0.13, 0.15 (I = 0.025); PI→PD at e = 0.3: u1 = 0.23, b = -0.12 (see above)
    # PD e = 0.3: 0.15 - 0.09 = 0.06 (ramp 3/4)
    # PD→PI at e = 0.3 while the ramp runs: the old branch (PD) would give 0.15 + (-0.12)·2/4 = 0.09;
    #   PI fresh: I = 0.015, 0.15 + 0.03 = 0.18; new b = 0.09 - 0.18 = -0.09; u1 = 0.09
    # PI e = 0.3: I = 0.030, raw 0.15 + 0.06 = 0.21, offset -0.09·3/4 = -0.0675 → 0.1425
    comp = make()
    got = run(comp, [(0.1, STRAIGHT), (0.2, STRAIGHT), (0.2, STRAIGHT), (0.3, CURVE), (0.3, CURVE),
                     (0.3, STRAIGHT), (0.3, STRAIGHT)])
    assert_sequence(got, [(0.06, "PI"), (0.13, "PI"), (0.15, "PI"), (0.23, "PD"), (0.06, "PD"),
                          (0.09, "PI"), (0.1425, "PI")])


def test_switch_back_from_pi_during_a_running_ramp():
    # PD: e = 0.1 → 0.05, e = 0.2 → 0.30; PD→PI at e = 0.2: u1 = 0.10, b = -0.02 (see above)
    # PI→PD at e = 0.2 one sample later: the old branch (PI) would give I = 0.01 + 0.01 = 0.02,
    #   0.10 + 0.04 + (-0.02)·3/4 = 0.125; PD fresh: 0.10 + 0 = 0.10; b = 0.025; u1 = 0.125
    # PD e = 0.2: 0.10 + 0.025·3/4 = 0.11875
    comp = make()
    got = run(comp, [(0.1, CURVE), (0.2, CURVE), (0.2, STRAIGHT), (0.2, CURVE), (0.2, CURVE)])
    assert_sequence(got, [(0.05, "PD"), (0.30, "PD"), (0.10, "PI"), (0.125, "PD"), (0.11875, "PD")])


def test_switch_pd_to_pi_carries_the_derivative_term_of_the_switching_sample():
    # PD: 0.05, 0.30; switch at e = 0.3 (straight): PD would give 0.15 + 0.1·0.1/0.05 = 0.35;
    #   PI fresh: I = 0.015, 0.15 + 0.03 = 0.18; b = 0.17; u1 = 0.35
    # PI e = 0.3: I = 0.03, 0.21 + 0.17·3/4 = 0.3375
    comp = make()
    got = run(comp, [(0.1, CURVE), (0.2, CURVE), (0.3, STRAIGHT), (0.3, STRAIGHT)])
    assert_sequence(got, [(0.05, "PD"), (0.30, "PD"), (0.35, "PI"), (0.3375, "PI")])


# ------------------------------------------------------------------------------ anti-windup, true time


def test_integrates_only_the_applied_share():
    # share 0 (u1 scheduled to 0): I stays 0; share 0.5: half of Δt·ê
    comp = make()
    for _ in range(400):                                 # 20 s at T
        comp.step(0.05, STRAIGHT, share=0.0)
    assert comp.integral == 0.0
    comp.step(0.05, STRAIGHT, share=0.5)
    assert comp.integral == pytest.approx(0.5 * T * 0.05, abs=1e-15)


def test_integral_term_alone_never_exceeds_the_output_limit():
    # ki = 2, limit 0.1 rad → |I| ≤ 0.05 rad·s; e = 1 for 10 samples would give I = 0.5
    comp = PiPdCompensator(KP, KI, KD, T, W0, max_output_rad=0.1)
    for _ in range(10):
        u1, _ = comp.step(1.0, STRAIGHT)
    assert comp.integral == pytest.approx(0.05) and KI * comp.integral == pytest.approx(0.1)
    assert u1 == pytest.approx(KP * 1.0 + 0.1)
    for _ in range(10):
        comp.step(-1.0, STRAIGHT)                        # crossing resets, then clamps the other way
    assert comp.integral == pytest.approx(-0.05)


def test_hold_integral_takes_back_the_last_increment():
    comp = make()
    comp.step(0.1, STRAIGHT)                             # I = 0.005
    comp.step(0.2, STRAIGHT)                             # I = 0.015 (+0.010)
    assert comp.last_increment == pytest.approx(0.010)
    comp.hold_integral()
    assert comp.integral == pytest.approx(0.005) and comp.last_increment == 0.0


def test_true_elapsed_time_for_integrator_and_derivative():
    # PI: I += Δt·e with Δt = 2T (a missed grid cycle); PD: (e − e_prev)/Δt
    comp = make()
    comp.step(0.1, STRAIGHT)                             # I = 0.005
    comp.step(0.1, STRAIGHT, dt=2 * T)                   # I = 0.005 + 0.01 = 0.015
    assert comp.integral == pytest.approx(0.015)
    pd = make()
    pd.step(0.1, CURVE)
    u1, _ = pd.step(0.2, CURVE, dt=2 * T)                # 0.5·0.2 + 0.1·0.1/0.1 = 0.2
    assert u1 == pytest.approx(0.2)
