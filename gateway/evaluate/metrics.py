"""Closed-loop metrics, defined once here and in the README (issue 5).

All inputs are SI arrays sampled on a common time base. Each metric is a pure function so it can be
checked against hand-computed trajectories.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

# A rate reversal smaller than this is not oscillation. Counted on the low-passed angle (below).
REVERSAL_THRESHOLD_RAD_S = np.deg2rad(10.0)
# Oscillation a person sees and a planner causes lives below a few Hz; the steering ECU's disturbance
# (rack load, 0.1 s correlation) adds broadband rate on top. The "low-passed" figures use a zero-phase
# 2nd-order Butterworth at this cut-off, so they measure the swings, not the jitter.
OSCILLATION_CUTOFF_HZ = 2.0


def rms(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x * x))) if x.size else 0.0


def rate(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Finite-difference rate dx/dt (forward differences, length N-1)."""
    return np.diff(np.asarray(x, dtype=float)) / np.diff(np.asarray(t, dtype=float))


def excursion_extremes(t: np.ndarray, angle: np.ndarray,
                       threshold_rad_s: float = REVERSAL_THRESHOLD_RAD_S) -> list[float]:
    """Extreme steering rate of each excursion beyond ±threshold, in time order, alternating in sign.

    An excursion starts when the rate leaves the band on one side and lasts until it leaves on the
    other side (hysteresis), so noise inside the band never counts.
    """
    extremes: list[float] = []
    for value in rate(t, angle):
        if abs(value) <= threshold_rad_s:
            continue
        if extremes and np.sign(extremes[-1]) == np.sign(value):
            if abs(value) > abs(extremes[-1]):
                extremes[-1] = float(value)
        else:
            extremes.append(float(value))
    return extremes


def rate_reversals(t: np.ndarray, angle: np.ndarray,
                   threshold_rad_s: float = REVERSAL_THRESHOLD_RAD_S) -> tuple[int, float]:
    """(number of steering-rate reversals, their mean peak-to-peak amplitude in rad/s)."""
    ext = excursion_extremes(t, angle, threshold_rad_s)
    if len(ext) < 2:
        return 0, 0.0
    swings = np.abs(np.diff(ext))
    return len(ext) - 1, float(np.mean(swings))


def low_pass(t: np.ndarray, x: np.ndarray, cutoff_hz: float = OSCILLATION_CUTOFF_HZ) -> np.ndarray:
    """Zero-phase 2nd-order Butterworth low-pass (scipy filtfilt) of a uniformly sampled signal."""
    from scipy.signal import butter, filtfilt

    x = np.asarray(x, dtype=float)
    fs = 1.0 / float(np.median(np.diff(t)))
    if len(x) < 16 or cutoff_hz >= 0.5 * fs:
        return x
    b, a = butter(2, cutoff_hz, fs=fs)
    return filtfilt(b, a, x)


def lateral_jerk_cost(t: np.ndarray, a_lat: np.ndarray) -> float:
    """comma.ai controls-challenge jerk cost: mean((Δa_lat/Δt)²)·100."""
    j = rate(t, a_lat)
    return float(np.mean(j * j) * 100.0) if j.size else 0.0


def improvement_pct(original: float, optimized: float) -> float:
    """Reduction in % against the original (positive = better); 0 when the original is 0."""
    return 0.0 if original == 0 else 100.0 * (original - optimized) / original


@dataclass(frozen=True)
class RunMetrics:
    """The figures one closed-loop run is judged by (SI units, angles of the steering wheel)."""

    max_abs_lateral_error_m: float
    rms_lateral_error_m: float
    rms_heading_error_rad: float
    rms_sw_rate_rad_s: float
    rms_sw_rate_lowpass_rad_s: float
    sw_rate_reversals: int
    sw_reversal_amplitude_rad_s: float
    peak_abs_lateral_accel_m_s2: float
    lateral_jerk_cost: float
    cones_hit: int
    lane_violation_s: float
    mode_time_s: dict
    mean_gain: float            # mean share of u1 the gain schedule let through, 0 … 1 (NaN: no records)
    applied_share: float = 0.0  # share of cycles in which a correction u1 ≠ 0 was applied, 0 … 1

    def as_dict(self) -> dict:
        return asdict(self)


def mode_time(t: np.ndarray, modes: list[str]) -> dict[str, float]:
    """Seconds spent in each compensator mode (each sample holds until the next)."""
    t = np.asarray(t, dtype=float)
    if len(t) < 2:
        return {}
    dt = np.diff(t, append=t[-1] + (t[-1] - t[-2]))
    out: dict[str, float] = {}
    for mode, d in zip(modes, dt, strict=True):
        out[mode] = out.get(mode, 0.0) + float(d)
    return out


# A traffic cone's base radius (ISO 3888-1 uses standard cones, about 0.15 m at the base).
CONE_RADIUS_M = 0.15


def cones_hit(result) -> int:
    """Cones the car body (a rectangle with the overhangs) touched at any step of the run."""
    cones = np.asarray(result.scenario.cones, dtype=float).reshape(-1, 2)
    if cones.size == 0:
        return 0
    v = result.settings.params.vehicle
    front = v.lf + v.front_overhang_m + CONE_RADIUS_M
    rear = v.lr + v.rear_overhang_m + CONE_RADIUS_M
    half = 0.5 * v.width_m + CONE_RADIUS_M
    c, s = np.cos(result.yaw)[:, None], np.sin(result.yaw)[:, None]
    dx = cones[None, :, 0] - result.x[:, None]
    dy = cones[None, :, 1] - result.y[:, None]
    xb = c * dx + s * dy                       # cone position in the body frame
    yb = -s * dx + c * dy
    touched = (xb <= front) & (xb >= -rear) & (np.abs(yb) <= half)
    return int(np.count_nonzero(np.any(touched, axis=0)))


def run_metrics(result, records: list[dict]) -> RunMetrics:
    """All figures of one closed-loop run (`dbw_gateway.sim.runner.SimResult` + the gateway's cycle records).

    The steering figures use the true steering-wheel angle of the simulator: sensor noise and 0.1 deg
    quantisation are not oscillation of the wheel.
    """
    t = result.t
    sw = result.sw_angle_true
    sw_lp = low_pass(t, sw)
    count, amplitude = rate_reversals(t, sw_lp)
    dt = float(np.median(np.diff(t)))
    violations = result.lane_violations()
    hit_steps = {tt for tt, _ in violations}
    return RunMetrics(
        max_abs_lateral_error_m=float(np.max(np.abs(result.lateral_error))),
        rms_lateral_error_m=rms(result.lateral_error),
        rms_heading_error_rad=rms(result.heading_error),
        rms_sw_rate_rad_s=rms(rate(t, sw)),
        rms_sw_rate_lowpass_rad_s=rms(rate(t, sw_lp)),
        sw_rate_reversals=count,
        sw_reversal_amplitude_rad_s=amplitude,
        peak_abs_lateral_accel_m_s2=float(np.max(np.abs(result.lat_accel))),
        lateral_jerk_cost=lateral_jerk_cost(t, result.lat_accel),
        cones_hit=cones_hit(result),
        lane_violation_s=len(hit_steps) * dt,
        mode_time_s=mode_time(np.array([r["t"] for r in records]), [r["mode"] for r in records])
        if len(records) >= 2 else {},
        mean_gain=float(np.mean([r["gain"] for r in records])) if records else math.nan,
        applied_share=applied_share(records),
    )


def applied_share(records: list[dict]) -> float:
    """Share of cycle records in which a correction was applied (not pass-through and u1 ≠ 0), 0 … 1."""
    if not records:
        return 0.0
    n = sum(1 for r in records if r.get("mode") != "passthrough" and r.get("u1"))
    return n / len(records)
