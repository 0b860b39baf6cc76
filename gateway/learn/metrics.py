"""The paper's evaluation indexes for predicted steering errors: CC (eq. 6) and CE (eq. 7)."""

from __future__ import annotations

import numpy as np


def _pair(measured, predicted) -> tuple[np.ndarray, np.ndarray]:
    h_get = np.asarray(measured, dtype=float).ravel()
    h_pre = np.asarray(predicted, dtype=float).ravel()
    if h_get.shape != h_pre.shape:
        raise ValueError(f"measured has {h_get.size} samples, predicted {h_pre.size}")
    if h_get.size < 2:
        raise ValueError("need at least 2 samples")
    return h_get, h_pre


def correlation_coefficient(measured, predicted) -> float:
    """Eq. (6): Pearson correlation between measured H_get and predicted H_pre (nan if one is constant)."""
    h_get, h_pre = _pair(measured, predicted)
    d_get = h_get - h_get.mean()
    d_pre = h_pre - h_pre.mean()
    denom = np.sqrt(np.sum(d_pre ** 2)) * np.sqrt(np.sum(d_get ** 2))
    return float(np.sum(d_get * d_pre) / denom) if denom > 0 else float("nan")


def coefficient_of_efficiency(measured, predicted) -> float:
    """Eq. (7): Nash–Sutcliffe efficiency, 1 − SSE / variance of the measured (1 = perfect, 0 = the mean)."""
    from sklearn.metrics import r2_score  # the same formula (the coefficient of determination)

    h_get, h_pre = _pair(measured, predicted)
    return float(r2_score(h_get, h_pre)) if np.ptp(h_get) > 0 else float("nan")


def rmse(measured, predicted) -> float:
    h_get, h_pre = _pair(measured, predicted)
    return float(np.sqrt(np.mean((h_pre - h_get) ** 2)))


def evaluate(measured, predicted) -> dict[str, float]:
    """CC, CE and RMSE (rad) in one dict, the row of Table II."""
    return {"cc": correlation_coefficient(measured, predicted),
            "ce": coefficient_of_efficiency(measured, predicted),
            "rmse": rmse(measured, predicted),
            "n": int(np.asarray(measured).size)}
