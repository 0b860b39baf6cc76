"""`calibrate`'s delay check on position-loop actuators (issue 11): accepted when engaged, refused when not.

The wheel is the simulator's own position loop (EPS or hydraulic, `sim.world`'s parameters) driven by the
command delayed 0.2 s, as the ECU does; the command weaves hard enough to pin the wheel at its rate
limit for stretches, as the family's pass-through drives do. What must hold: the rate limit is read off
the log (where the wheel's rate piles up), the delay check accepts the engaged actuator with τ at
0.2 s + its low-frequency lag 2ζ/ωn, and refuses a wheel that does not follow the command.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dbw_gateway.errors import UserError
from dbw_gateway.learn.actuator_fit import RATE_LIMIT_RAD_S, observed_rate_limit
from dbw_gateway.learn.analyze import delay_report
from dbw_gateway.learn.calibrate import FIG7_MAX_SHIFT_S, _drop_rate_limited, check_delay_identifiable
from dbw_gateway.learn.table import AlignedTable
from dbw_gateway.sim.actuators import PositionLoop
from dbw_gateway.sim.params import PositionLoopParams
from dbw_gateway.sim.world import actuator_params, vehicle_params

PERIOD_S = 0.01
ECU_DELAY_S = 0.2
DRIVE_S = 90.0


def _command(seed: int) -> np.ndarray:
    """Calm curves with a 1 Hz weave of 1.8 rad every 15 s (11 rad/s: past any actuator's limit)."""
    t = np.arange(0.0, DRIVE_S, PERIOD_S)
    rng = np.random.default_rng(seed)
    calm = sum(rng.uniform(0.1, 0.4) * np.sin(2 * np.pi * rng.uniform(0.05, 0.3) * t + rng.uniform(0, 6))
               for _ in range(4))
    weave = 1.8 * np.sin(2 * np.pi * 1.0 * t) * ((t % 15.0) < 4.0)
    return np.asarray(calm + weave, dtype=float)


def _wheel(params: PositionLoopParams, command: np.ndarray, engaged: bool = True) -> np.ndarray:
    """θ of the position loop following u(t − 0.2 s), or left alone (`engaged` False), plus sensor noise."""
    loop = PositionLoop(params, vehicle_params("escort"), PERIOD_S)
    shift = int(round(ECU_DELAY_S / PERIOD_S))
    out = np.empty(command.size)
    for k in range(command.size):
        loop.step(float(command[max(k - shift, 0)]) if engaged else None, RATE_LIMIT_RAD_S, 0.0, 0.0)
        out[k] = loop.angle
    return out + np.random.default_rng(7).normal(0.0, 0.002, command.size)


def _table(command: np.ndarray, angle: np.ndarray) -> AlignedTable:
    n = command.size
    return AlignedTable(period_s=PERIOD_S, columns={
        "t": np.arange(n) * PERIOD_S, "segment": np.zeros(n, dtype=int), "valid": np.ones(n, dtype=bool),
        "command_in": command, "measured_angle": angle})


def _expected_tau(params: PositionLoopParams) -> float:
    """The delay that best aligns θ with u: the ECU's plus the loop's low-frequency lag 2ζ/ωn."""
    return ECU_DELAY_S + 2.0 * params.damping_ratio / params.omega_n


@pytest.mark.parametrize("actuator, limit_deg_s", [("eps", None), ("hydraulic", None), ("hydraulic", 300.0)])
def test_an_engaged_position_loop_is_accepted_with_its_lag_in_tau(actuator, limit_deg_s):
    params = actuator_params("escort", actuator)
    if limit_deg_s is not None:     # slower than the ECU default's 70 %: only the observed limit finds it
        params = dataclasses.replace(params, rate_max_rad_s=math.radians(limit_deg_s))
    command = _command(1)
    fine = _table(command, _wheel(params, command))
    limit, seen = observed_rate_limit(fine)
    assert seen and abs(limit - params.rate_max_rad_s) < 0.03 * params.rate_max_rad_s
    _drop_rate_limited(fine, fine)
    delay = delay_report(fine, max_shift_s=FIG7_MAX_SHIFT_S)
    check_delay_identifiable(delay)                     # does not raise
    assert abs(delay["ours"]["tau_s"] - _expected_tau(params)) <= 0.03
    assert abs(delay["xcorr"]["tau_s"] - _expected_tau(params)) <= 0.03


def test_with_the_rate_limited_rows_in_tau_takes_the_limit_for_delay():
    # why the rows go: at the limit θ lags by whatever the limit makes it, and τ grows with those rows
    # (here 0.42 s for 0.34 s, the peak still 0.97: the floor alone would not catch it)
    params = actuator_params("escort", "hydraulic")
    command = _command(1)
    delay = delay_report(_table(command, _wheel(params, command)), max_shift_s=FIG7_MAX_SHIFT_S)
    assert delay["ours"]["tau_s"] > _expected_tau(params) + 0.05
    assert delay["xcorr"]["tau_s"] > _expected_tau(params) + 0.05


def test_a_plant_that_never_reaches_its_limit_shows_no_pile_up():
    command = 0.3 * _command(2) / 1.8 * 0.2 + 0.5 * np.sin(2 * np.pi * 0.2 * np.arange(0.0, DRIVE_S, PERIOD_S))
    fine = _table(command, _wheel(actuator_params("escort", "eps"), command))
    assert observed_rate_limit(fine) == (RATE_LIMIT_RAD_S, False)


@pytest.mark.parametrize("case", ["disengaged", "unrelated"])
def test_a_wheel_that_does_not_follow_the_command_is_refused(case):
    params = actuator_params("escort", "eps")
    command = _command(1)
    angle = _wheel(params, command, engaged=False) if case == "disengaged" else _wheel(params, _command(3))
    fine = _table(command, angle)
    _drop_rate_limited(fine, fine)
    with pytest.raises(UserError, match="does not follow the command: is the ECU engaged"):
        check_delay_identifiable(delay_report(fine, max_shift_s=FIG7_MAX_SHIFT_S))
