"""Actuator-delay identification: the paper's Fig. 7 shift analysis and a cross-correlation estimator.

Two independent estimates of the transport delay τ between the steering command u(t) and the measured
steering-wheel angle θ(t), so that one can check the other:

* `shift_rmse_curve` (Fig. 7): shift the command right by Δt (0.02 … 0.40 s), take the RMSE between
  θ(t) and u(t − Δt); τ is the shift with the smallest RMSE, and 1 − RMSE(τ)/RMSE(0) is the share of
  the command-tracking error that the delay explains (paper: τ = 0.2 s, 71.3 %).
* `xcorr_delay`: the lag of the peak Pearson correlation between u(t − lag) and θ(t), refined between
  samples, with the peak correlation as confidence (openpilot's lag estimator rejects a peak < 0.95).

`straight_curve_rmse` gives Fig. 6's split of the unshifted error at |angle| 0.2 rad.

Plain numpy, SI (rad, s). Every shift is evaluated on the same window of samples (those with t − Δt_max
inside the record), so the RMSE values of one curve are comparable with each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.signal import correlate, correlation_lags

from ..errors import UserError
from ..online import parabolic_peak

# What the paper reports (section III.B, Figs. 6 and 7); shown beside our numbers.
PAPER_FIG7 = {
    "tau_s": 0.20,
    "rmse_unshifted": 0.254,
    "rmse_at_tau": 0.0713,
    "share_explained": 0.713,
    "rmse_straight": 0.0581,
    "rmse_curve": 0.3218,
    "straight_threshold_rad": 0.2,
}

STRAIGHT_THRESHOLD_RAD = 0.2  # Fig. 6: |steering-wheel angle| below this is "straight road"
OPENPILOT_MIN_CONFIDENCE = 0.95  # openpilot's lagd rejects a correlation peak below this


def default_shifts(step_s: float = 0.02, max_shift_s: float = 0.40) -> np.ndarray:
    """0, step, 2·step, …, max_shift (Fig. 7's grid: 0.02 … 0.40 s, plus 0 for the reference RMSE)."""
    count = int(round(max_shift_s / step_s))
    return np.arange(count + 1) * step_s


@dataclass(frozen=True)
class DelayCurve:
    """Fig. 7: RMSE(θ(t), u(t − Δt)) over the shifts Δt, and what it says about the delay."""

    shifts_s: np.ndarray
    rmse: np.ndarray          # rad, one per shift
    tau_s: float              # shift with the smallest RMSE
    rmse_unshifted: float     # RMSE at Δt = 0, rad
    rmse_at_tau: float        # rad
    share_explained: float    # 1 − RMSE(τ)/RMSE(0): share of the error the delay explains
    n_samples: int            # samples in the common evaluation window

    def to_dict(self) -> dict:
        return {
            "shifts_s": [round(float(s), 6) for s in self.shifts_s],
            "rmse": [float(r) for r in self.rmse],
            "tau_s": self.tau_s,
            "rmse_unshifted": self.rmse_unshifted,
            "rmse_at_tau": self.rmse_at_tau,
            "share_explained": self.share_explained,
            "n_samples": self.n_samples,
        }


@dataclass(frozen=True)
class StraightCurveSplit:
    """Fig. 6: RMSE of u − θ on straight (|angle| < threshold) and curve (|angle| ≥ threshold) samples."""

    threshold_rad: float
    rmse_all: float
    rmse_straight: float      # nan when there is no straight sample
    rmse_curve: float         # nan when there is no curve sample
    n_straight: int
    n_curve: int

    def to_dict(self) -> dict:
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                for k, v in self.__dict__.items()}


@dataclass(frozen=True)
class XcorrDelay:
    """Cross-correlation delay estimate; `confidence` is the peak Pearson correlation (−1 … 1)."""

    tau_s: float              # refined between samples (parabola through the peak and its neighbours)
    tau_samples: int          # integer lag of the peak
    confidence: float
    lags_s: np.ndarray
    correlation: np.ndarray

    @property
    def trusted(self) -> bool:
        """openpilot's rule: use the estimate only if the correlation peak reaches 0.95."""
        return self.confidence >= OPENPILOT_MIN_CONFIDENCE

    def to_dict(self) -> dict:
        return {"tau_s": self.tau_s, "tau_samples": self.tau_samples, "confidence": self.confidence,
                "trusted": self.trusted, "lags_s": [round(float(v), 6) for v in self.lags_s],
                "correlation": [float(c) for c in self.correlation]}


def _as_series(name: str, values, length: int | None = None) -> np.ndarray:
    array = np.asarray(values, dtype=float)
    if array.ndim != 1:
        raise UserError(f"delay analysis: '{name}' must be one-dimensional, got shape {array.shape}")
    if length is not None and array.shape[0] != length:
        raise UserError(f"delay analysis: '{name}' has {array.shape[0]} samples, expected {length}")
    if not np.all(np.isfinite(array)):
        raise UserError(f"delay analysis: '{name}' holds {int(np.sum(~np.isfinite(array)))} non-finite values")
    return array


def _command_at(t_query: np.ndarray, t: np.ndarray, u: np.ndarray, hold: str) -> np.ndarray:
    if hold == "previous":  # the ECU holds the last command until the next frame (zero-order hold)
        index = np.searchsorted(t, t_query + 1e-9, side="right") - 1
        return u[np.clip(index, 0, None)]
    if hold == "linear":
        return np.interp(t_query, t, u)
    raise UserError(f"delay analysis: hold must be 'previous' or 'linear', got {hold!r}")


def _shift_sse(t_s, command, measured, shifts: np.ndarray, hold: str = "previous") -> tuple[np.ndarray, int]:
    """Sum of squared θ(t) − u(t − Δt) per shift over the run's common window, and the window size."""
    t = _as_series("t_s", t_s)
    u = _as_series("command", command, t.shape[0])
    theta = _as_series("measured", measured, t.shape[0])
    if t.shape[0] < 3 or np.any(np.diff(t) <= 0):
        raise UserError("delay analysis: time stamps must increase strictly and hold at least 3 samples")
    window = t - shifts.max() >= t[0]
    t_eval = t[window]
    theta_eval = theta[window]
    sse = np.array([np.sum((theta_eval - _command_at(t_eval - dt, t, u, hold)) ** 2) for dt in shifts])
    return sse, int(window.sum())


def _checked_shifts(shifts_s) -> np.ndarray:
    shifts = default_shifts() if shifts_s is None else _as_series("shifts_s", shifts_s)
    if shifts.size == 0 or np.any(shifts < 0):
        raise UserError("delay analysis: shifts must be a non-empty list of values >= 0 s")
    if not np.any(np.isclose(shifts, 0.0)):
        shifts = np.concatenate([[0.0], shifts])  # RMSE(0) is the reference of the delay share
    return shifts


def _curve(shifts: np.ndarray, sse: np.ndarray, n: int) -> DelayCurve:
    rmse = np.sqrt(sse / n)
    best = int(np.argmin(rmse))
    rmse0 = float(rmse[int(np.flatnonzero(np.isclose(shifts, 0.0))[0])])
    share = 1.0 - float(rmse[best]) / rmse0 if rmse0 > 0 else 0.0
    return DelayCurve(shifts_s=shifts, rmse=rmse, tau_s=float(shifts[best]), rmse_unshifted=rmse0,
                      rmse_at_tau=float(rmse[best]), share_explained=share, n_samples=n)


def shift_rmse_curve(t_s, command, measured, shifts_s=None, hold: str = "previous") -> DelayCurve:
    """Fig. 7. RMSE between θ(t) and the command shifted right by each Δt.

    The shifted command u(t − Δt) is the latest command sample at or before t − Δt (`hold="previous"`,
    what the ECU does with command frames), or linear interpolation (`hold="linear"`). `t_s` must
    increase strictly; samples need not be uniform. For Δt finer than the sample period (the paper's
    0.02 s grid) analyse a dataset at a finer period (e.g. 0.01 s). All shifts use the same window:
    the samples with t − max(Δt) ≥ t[0]. Δt = 0 is always evaluated (it is the reference).
    """
    return pooled_shift_rmse_curve([(t_s, command, measured)], shifts_s, hold)


def pooled_shift_rmse_curve(runs, shifts_s=None, hold: str = "previous") -> DelayCurve:
    """Fig. 7 over several contiguous runs (t_s, command, measured): squared errors pooled over all runs.

    Use it for logs with gaps or several logs: a shift never reaches across a run boundary.
    Runs shorter than the largest shift are skipped; if none is long enough, `UserError`.
    """
    shifts = _checked_shifts(shifts_s)
    total = np.zeros(shifts.shape[0])
    count = 0
    for t_s, command, measured in runs:
        t = np.asarray(t_s, dtype=float)
        if t.shape[0] < 3 or t[-1] - t[0] < shifts.max() + 2 * np.min(np.diff(t), initial=np.inf):
            continue
        sse, n = _shift_sse(t, command, measured, shifts, hold)
        total += sse
        count += n
    if count < 2:
        raise UserError(f"delay analysis: no run is longer than the largest shift {shifts.max():.3f} s")
    return _curve(shifts, total, count)


def _rmse(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(values ** 2))) if values.size else float("nan")


def straight_curve_rmse(command, measured, threshold_rad: float = STRAIGHT_THRESHOLD_RAD,
                        split_on=None) -> StraightCurveSplit:
    """Fig. 6. RMSE of the unshifted error u − θ, split by |angle| at `threshold_rad`.

    The split is on the measured steering-wheel angle unless `split_on` (same length) is given.
    """
    u = _as_series("command", command)
    theta = _as_series("measured", measured, u.shape[0])
    angle = theta if split_on is None else _as_series("split_on", split_on, u.shape[0])
    if u.size == 0:
        raise UserError("delay analysis: no samples")
    error = u - theta
    straight = np.abs(angle) < threshold_rad
    return StraightCurveSplit(threshold_rad=float(threshold_rad), rmse_all=_rmse(error),
                              rmse_straight=_rmse(error[straight]), rmse_curve=_rmse(error[~straight]),
                              n_straight=int(straight.sum()), n_curve=int((~straight).sum()))


def xcorr_delay(command, measured, period_s: float, max_delay_s: float = 0.5) -> XcorrDelay:
    """Delay as the lag of the peak Pearson correlation between u(t − lag) and θ(t).

    Needs uniformly sampled series at `period_s`. Every lag uses the same window (the last
    N − max_lag samples of θ), so the correlations compare fairly. The peak is refined between
    samples by a parabola through it and its neighbours; `confidence` is the peak correlation.
    """
    u = _as_series("command", command)
    theta = _as_series("measured", measured, u.shape[0])
    if not (np.isfinite(period_s) and period_s > 0):
        raise UserError(f"delay analysis: period_s must be > 0, got {period_s}")
    max_lag = int(round(max_delay_s / period_s))
    if max_lag < 1 or u.shape[0] < max_lag + 3:
        raise UserError(f"delay analysis: need more than {max_lag + 3} samples for a "
                        f"{max_delay_s} s lag search, got {u.shape[0]}")
    n = u.shape[0] - max_lag
    target = theta[max_lag:] - theta[max_lag:].mean()
    # scipy: Σ_j u[k + j]·target[j] for every window start k (target has zero mean, so the window's
    # own mean drops out of the numerator); the lag of window k is max_lag − k
    numerator = correlate(u, target, mode="valid")
    lag_of_window = max_lag - correlation_lags(u.shape[0], n, mode="valid")
    windows = sliding_window_view(u, n)
    spread = np.sqrt(np.sum((windows - windows.mean(axis=1, keepdims=True)) ** 2, axis=1))
    denominator = np.sqrt(np.sum(target ** 2)) * spread
    safe = np.where(denominator > 0, denominator, 1.0)
    correlation = np.empty(max_lag + 1)
    correlation[lag_of_window] = np.where(denominator > 0, numerator / safe, 0.0)
    peak = int(np.argmax(correlation))
    refined = parabolic_peak(correlation, peak)
    return XcorrDelay(tau_s=refined * period_s, tau_samples=peak, confidence=float(correlation[peak]),
                      lags_s=np.arange(max_lag + 1) * period_s, correlation=correlation)
