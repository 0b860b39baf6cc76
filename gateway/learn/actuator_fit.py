"""Fit the simulator's `delay` actuator (transport delay + first-order lag) to a car's own logs.

Why: `calibrate` estimates in the simulator how the new model does in closed loop, on a plant whose
steering actuator behaves like the logged one. The model fitted is the simulator ECU's signal path
without its small non-linearities: θ̂ = rate_limit(lag_tc(u(t − d))), the command u as the ECU received
it (command_out when logged, else command_in), θ the measured steering-wheel angle, on the 0.01 s grid.
(d, tc) minimise RMSE(θ − θ̂) over every valid run, on a grid (d in steps of the table period,
tc from 0 to `LAG_GRID_S[-1]`).

Why the rate limit is in the model: the simulator that the closed-loop estimate drives limits the
actuator's rate (the ECU default, 500 deg/s), and a log where the car weaves hits it. A pure lag fitted
to a rate-limited weave takes the limit's phase loss for lag: on issue 11's test plant (0.30 s, 0.05 s;
three 25 s drives, one weaving to 5.6 rad at 1 Hz) the lag-only fit gave 0.12 s (that drive alone
0.18 s, RMSE 0.26 rad), the rate-limited fit 0.05 s (RMSE 0.16 → 0.058 rad).
The limit is the one the log shows (`observed_rate_limit`: where the wheel's rate piles up; the ECU
default when it does not), and the closed-loop estimate's plant gets the same one.

The fitted d is the dead time seen in the log, which includes the age of the reports at sampling
(latest-value alignment: on average half a report period) — so half the measured-angle report period
is subtracted to give the actuator's own delay.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import UserError
from ..sim.params import EcuParams
from .table import AlignedTable, valid_runs

MAX_DELAY_S = 0.6                       # longer dead times are outside what the compensator targets
LAG_GRID_S = (0.0, 0.005, 0.01, 0.02, 0.03, 0.05, 0.08, 0.12, 0.18, 0.25)   # first-order time constants
MIN_RUN_S = 1.0                         # a run shorter than this carries too little of the response
RATE_LIMIT_RAD_S = EcuParams().rate_max_rad_s   # the simulator ECU's default rate limit (SVEL = 0)
RATE_LIMITED_SHARE = 0.7                # |dθ/dt| at this share of the rate limit: the limit shapes θ
RATE_LIMITED_MARGIN_S = 0.5             # rows this close to a rate-limited one are left out too
RATE_SMOOTHING_S = 0.04                 # two report periods: the 50 Hz angle steps on the fine grid
RATE_BIN_RAD_S = math.radians(10.0)     # histogram bin of the wheel's rate for the pile-up search
RATE_PILEUP_FROM = 0.2                  # search the pile-up above this share of the default limit (100 deg/s)
RATE_PILEUP_BELOW_RAD_S = math.radians(100.0)   # the pile-up is compared with the rates this far below it
RATE_PILEUP_CONTRAST = 3.0              # peak bin / median bin below it: the family's limited logs 13-14
RATE_PILEUP_MIN_SHARE = 0.01            # rows at the pile-up: at least this share of the valid rows


@dataclass(frozen=True)
class ActuatorFit:
    """Delay and lag of the logged steering actuator, and how well that model explains θ."""

    delay_s: float              # actuator transport delay (report sampling age removed)
    lag_s: float                # first-order time constant
    dead_time_s: float          # the delay seen in the aligned log (delay_s + sampling age)
    sampling_age_s: float       # half the measured-angle report period
    rmse_rad: float             # RMSE(θ − θ̂) at the optimum
    rmse_unmodelled_rad: float  # RMSE(θ − u): the error with no actuator model
    samples: int
    rate_limit_rad_s: float = RATE_LIMIT_RAD_S   # the rate limit in the model (observed_rate_limit's)

    def to_dict(self) -> dict:
        return asdict(self)


def _lag(u: np.ndarray, alpha: float, start: float, max_step: float) -> np.ndarray:
    """The simulator ECU's motor: a first-order lag (gain `alpha` per step) whose step is limited to
    `max_step` (rate limit × period), as gateway.sim.ecu applies it."""
    out = np.empty(u.size)
    motor = start
    for k, target in enumerate(u.tolist()):
        step = alpha * (target - motor)
        motor += max(-max_step, min(max_step, step))
        out[k] = motor
    return out


def fit_actuator(table: AlignedTable, report_period_s: float,
                 rate_limit_rad_s: float = RATE_LIMIT_RAD_S) -> ActuatorFit:
    """Grid fit of (dead time, lag) on a fine table (period ≤ 0.02 s), the motor limited to
    `rate_limit_rad_s` (the one the log shows: the closed-loop estimate's plant gets it too)."""
    period = table.period_s
    max_shift = int(round(MAX_DELAY_S / period))
    runs = valid_runs(table, max(max_shift + 2, int(MIN_RUN_S / period)))
    if not runs:
        raise UserError(f"no valid stretch of {max(MAX_DELAY_S, MIN_RUN_S):g} s in the logs to fit the actuator")
    command = np.asarray(table.columns.get("command_out", table["command_in"]), dtype=float)
    if not np.all(np.isfinite(command[np.asarray(table["valid"], bool)])):
        command = np.asarray(table["command_in"], dtype=float)
    angle = np.asarray(table["measured_angle"], dtype=float)
    shifts = np.arange(max_shift + 1)
    sse = np.zeros((len(LAG_GRID_S), shifts.size))
    unmodelled = 0.0
    count = 0
    for run in runs:
        u, theta = command[run], angle[run]
        target = theta[max_shift:]
        unmodelled += float(np.sum((target - u[max_shift:]) ** 2))
        count += target.size
        for i, tc in enumerate(LAG_GRID_S):
            alpha = 1.0 if tc <= 0 else 1.0 - np.exp(-period / tc)
            lagged = _lag(u, alpha, float(theta[0]), rate_limit_rad_s * period)
            for j, shift in enumerate(shifts):
                predicted = lagged[max_shift - shift:lagged.size - shift]
                sse[i, j] += float(np.sum((target - predicted) ** 2))
    i, j = (int(k) for k in np.unravel_index(int(np.argmin(sse)), sse.shape))
    dead_time = float(shifts[j] * period)
    age = 0.5 * report_period_s
    return ActuatorFit(delay_s=max(dead_time - age, period), lag_s=float(LAG_GRID_S[i]), dead_time_s=dead_time,
                       sampling_age_s=age, rmse_rad=float(np.sqrt(sse[i, j] / count)),
                       rmse_unmodelled_rad=float(np.sqrt(unmodelled / count)), samples=count,
                       rate_limit_rad_s=float(rate_limit_rad_s))


def _wheel_rates(fine: AlignedTable) -> list[tuple[np.ndarray, np.ndarray]]:
    """(rows, smoothed |dθ/dt|) per log of the fine table (a rate never spans two logs)."""
    period = fine.period_s
    theta = np.asarray(fine["measured_angle"], dtype=float)
    segment = np.asarray(fine["segment"])
    width = max(1, int(round(RATE_SMOOTHING_S / period)))
    out = []
    for value in np.unique(segment):
        rows = np.flatnonzero(segment == value)
        if rows.size >= 2:
            out.append((rows, np.convolve(np.abs(np.gradient(theta[rows], period)), np.ones(width) / width,
                                          mode="same")))
    return out


def observed_rate_limit(fine: AlignedTable, default_rad_s: float = RATE_LIMIT_RAD_S) -> tuple[float, bool]:
    """The actuator's rate limit as the log shows it, and whether the log showed it.

    Why from the log: the limit is the actuator's (motor speed, valve flow), not on CAN and not in the
    config; the ECU default (`default_rad_s`, 500 deg/s) is only the simulator EPS's. A wheel held at its
    limit turns at that one rate for whole stretches, so the valid rows' |dθ/dt| piles up there: in the
    family's shadow logs 480-520 deg/s on EPS and 340-380 deg/s on the hydraulic actuators (360 deg/s),
    13-14 times the median bin of the 100 deg/s below, while a plant that never reaches its limit has
    no pile-up (counts fall with the rate). No pile-up: `default_rad_s`, False."""
    valid = np.asarray(fine["valid"], dtype=bool)
    rates = np.concatenate([rate[valid[rows]] for rows, rate in _wheel_rates(fine)] or [np.zeros(0)])
    rates = rates[np.isfinite(rates)]
    low = RATE_PILEUP_FROM * default_rad_s
    if rates.size == 0 or rates.max() <= low + RATE_PILEUP_BELOW_RAD_S:
        return default_rad_s, False
    counts, edges = np.histogram(rates, bins=np.arange(low, rates.max() + RATE_BIN_RAD_S, RATE_BIN_RAD_S))
    below = int(round(RATE_PILEUP_BELOW_RAD_S / RATE_BIN_RAD_S))
    peak = int(np.argmax(counts[below:])) + below
    reference = float(np.median(counts[peak - below:peak]))
    near = np.abs(rates - 0.5 * (edges[peak] + edges[peak + 1])) <= 1.5 * RATE_BIN_RAD_S
    if counts[peak] < RATE_PILEUP_CONTRAST * max(reference, 1.0) or near.mean() < RATE_PILEUP_MIN_SHARE:
        return default_rad_s, False
    return float(np.median(rates[near])), True


def rate_limited(fine: AlignedTable, rate_limit_rad_s: float = RATE_LIMIT_RAD_S) -> np.ndarray:
    """Rows of the fine table within `RATE_LIMITED_MARGIN_S` of the wheel turning at
    `RATE_LIMITED_SHARE` of the actuator's rate limit or faster (same log only).

    Why: there θ follows the rate limit, not the delay and lag of the linear actuator, and the
    compensator cannot speed the wheel up past the limit. On issue 11's test plant (0.30 s delay,
    0.05 s lag; 0.36 s with the lag and the ECU's one-step line) the pass-through car weaves into the
    limit, and with those rows Fig. 7's τ is 0.42 s (3 x 25 s) or 0.60 s, the search's edge (3 x 80 s);
    without them 0.36 s on both (9 % and 37 % of the rows)."""
    margin = int(round(RATE_LIMITED_MARGIN_S / fine.period_s))
    masked = np.zeros(fine.n_rows, dtype=bool)
    for rows, rate in _wheel_rates(fine):
        fast = (rate >= RATE_LIMITED_SHARE * rate_limit_rad_s).astype(float)
        masked[rows] = np.convolve(fast, np.ones(2 * margin + 1), mode="same") > 0.5
    return masked


def drop_rows(table: AlignedTable, fine: AlignedTable, masked: np.ndarray) -> float:
    """Mark `table`'s rows invalid where the nearest-in-time row of `fine` (same log) is `masked`;
    returns the share of `table`'s valid rows dropped."""
    t_fine, seg_fine = np.asarray(fine["t"], dtype=float), np.asarray(fine["segment"])
    t, segment = np.asarray(table["t"], dtype=float), np.asarray(table["segment"])
    valid = np.asarray(table["valid"], dtype=bool).copy()
    before = int(valid.sum())
    for value in np.unique(segment):
        rows, source = np.flatnonzero(segment == value), np.flatnonzero(seg_fine == value)
        if rows.size == 0 or source.size == 0:
            continue
        nearest = np.clip(np.searchsorted(t_fine[source], t[rows]), 0, source.size - 1)
        valid[rows] &= ~masked[source[nearest]]
    table.columns["valid"] = valid
    return 1.0 - float(valid.sum()) / before if before else 0.0
