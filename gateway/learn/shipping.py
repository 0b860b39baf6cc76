"""Write one trained predictor as the gateway's ONNX file, with full metadata, checked numerically.

The input layout is the gateway's: tap-major [x(t), x(t−T), …] over the model's own features (NARX:
features + error_in; BP: one tap). The check feeds the held-out windows to the file (onnxruntime)
and to the training library; a difference above the limit is an error, never a shipped file.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..model_meta import ModelMetadata
from .training import LINEAR, InputViews
from .windows import Windows

# Largest |onnxruntime − training library| on the held-out windows (both fed the same float32 inputs).
# The graphs compute in float32: the shipped model's fused graph equals scikit-learn to 4.9e-7 rad, but
# a model calibrated on one of the family's cars (larger hidden activations) reached 3.6e-6 rad
# (`evaluate family`, 2026-12-15): float32 rounding, not a wrong graph. The limit, 1e-5 rad (0.0006° of
# steering wheel), is 1/170 of the steering command's 0.1° resolution on the bus: far below anything
# the car can receive and above float32 rounding. The LSTM's torch export is held to the same limit.
EXPORT_LIMIT_RAD: dict[str, float] = {}
EXPORT_LIMIT_DEFAULT_RAD = 1e-5


def export_network(network: str, model: Any, features: tuple[str, ...], taps: int, tau_steps: int,
                   period_s: float, report: dict, train_w: Windows, test_w: Windows, path: str | Path) -> dict:
    """Write `model` (an all-data predictor of `train_all`) to `path`; returns the export record
    (path, bytes, max |Δ| against the training library, samples checked)."""
    from .export import (
        export_ensemble,
        export_linear,
        export_lstm_ensemble,
        library_versions,
        onnx_predict,
        utc_now,
    )

    test_v = InputViews(test_w, len(features))
    model_features = (*features, "error_in") if network == "narx" else features
    model_taps = 1 if network == "bp" else taps
    x_now = train_w.x[:, :len(model_features)]          # tap 0: the features as sampled at t
    entry = report["networks"][network]
    metrics: dict[str, Any] = {"test": entry["test"],
                               "table2": [r for r in report["table2"] if r["network"] == network],
                               "train_samples": report["train_samples"], "test_samples": report["test_samples"],
                               "train_seconds": entry["train_seconds"]}
    if network != LINEAR:
        metrics["starts"] = report["lstm_starts"] if network == "lstm" else report["starts"]
    if network == "lstm":
        metrics["epochs"] = report["lstm_epochs"]
    metadata = ModelMetadata(network=network, features=model_features, taps=model_taps, period_s=period_s,
                             tau_s=tau_steps * period_s,
                             input_min=tuple(float(v) for v in x_now.min(axis=0)),
                             input_max=tuple(float(v) for v in x_now.max(axis=0)),
                             training_data_sha256=report.get("training_data_sha256", ""), metrics=metrics,
                             versions=library_versions(include_torch=network == "lstm"), created_utc=utc_now())
    metadata.validate(str(path))
    if network == "lstm":
        path = export_lstm_ensemble(model, metadata, path)
        flat = test_v.inputs("tdnn")                     # what the gateway feeds: flat, newest tap first
        reference = model.predict(test_v.inputs("lstm"))  # torch on the chronological sequences
    else:
        path = export_linear(model.weights, model.bias, metadata, path) if network == LINEAR else \
            export_ensemble(model, metadata, path)
        flat = test_v.inputs(network)
        # the library on the float32 inputs the gateway feeds: rounding the inputs alone moves ê by up to
        # ~1e-6 rad on some models (large opposite-sign weights on collinear taps); that is not the file's
        # error, and the graph is compared with what it can see
        reference = model.predict(flat.astype(np.float32).astype(float))
    if flat.shape[1] != metadata.input_width:
        raise RuntimeError(f"{network}: held-out inputs have {flat.shape[1]} columns, metadata says "
                           f"{metadata.input_width}")
    difference = float(np.max(np.abs(onnx_predict(path, flat) - reference)))
    limit = EXPORT_LIMIT_RAD.get(network, EXPORT_LIMIT_DEFAULT_RAD)
    if difference > limit:
        raise RuntimeError(f"exported {network} model differs from the trained predictor by {difference:g} rad "
                           f"(limit {limit:g})")
    path = Path(path)
    return {"path": str(path), "bytes": path.stat().st_size, "max_abs_diff_vs_training_library": difference,
            "check_samples": int(flat.shape[0])}
