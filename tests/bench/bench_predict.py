"""Predict alone (OnnxPredictor.predict, one [1, n] sample) for one or more ONNX model files.

Interleaved rounds (A, B, A, B, …) so that load on the machine hits every file alike; prints p50 / p99
per file and the ratio of p50s to the first file. Run from the repository root:
    python tests/bench/bench_predict.py models/tdnn_default.onnx OTHER.onnx
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO))

from dbw_gateway.predictor import load_predictor  # noqa: E402

ROUNDS = 20
CALLS_PER_ROUND = 2000


def main(paths: list[str]) -> int:
    predictors = [load_predictor(p)[0] for p in paths]
    rng = np.random.default_rng(0)
    samples = {id(p): rng.normal(size=(64, p.metadata.input_width)).astype(np.float32) for p in predictors}
    times: dict[int, list[int]] = {id(p): [] for p in predictors}
    for _ in range(ROUNDS):
        for predictor in predictors:
            xs = samples[id(predictor)]
            out = times[id(predictor)]
            for i in range(CALLS_PER_ROUND):
                x = xs[i & 63]
                begin = time.perf_counter_ns()
                predictor.predict(x)
                out.append(time.perf_counter_ns() - begin)
    base = None
    for path, predictor in zip(paths, predictors, strict=True):
        us = np.asarray(times[id(predictor)][CALLS_PER_ROUND:]) / 1000.0   # first round = warm-up
        p50 = float(np.percentile(us, 50))
        base = base or p50
        print(f"{path}: p50 {p50:5.2f} µs  p99 {np.percentile(us, 99):6.2f} µs  ({p50 / base:.2f}x the first)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:] or [str(REPO / "models" / "tdnn_default.onnx")]))
