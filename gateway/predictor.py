"""The TDNN on the control path: one onnxruntime session, one thread, preallocated input and output.

Why IO binding: the input and output numpy arrays are bound to the session once (onnxruntime shares
their memory on the CPU), so a prediction is one copy of the feature vector into the bound input and
one `run_with_iobinding` call: no per-cycle allocation, about 2.5-4 µs on an (8, 6) MLP with 24 inputs
against about 6 µs for `session.run` (tests/bench/bench_cycle.py). One intra-op and one inter-op
thread with sequential execution: a small MLP gains nothing from threads and the control loop must
not compete with a thread pool for the CPU.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np
import onnxruntime as ort

from .digest import file_sha256
from .errors import UserError
from .model_meta import ModelMetadata, read_metadata


def session_options() -> ort.SessionOptions:
    """The control path's session options: single-threaded, sequential, fully optimised graph."""
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return options


class OnnxPredictor:
    """ê(t+τ) from the tapped feature vector, in rad."""

    def __init__(self, model_path: str | Path, metadata: ModelMetadata, sha256: str | None = None):
        """`sha256`: the file's digest when the caller has just computed it (config validation)."""
        path = Path(model_path)
        where = str(path)
        if not path.is_file():
            raise UserError(f"{where}: model file not found")
        self.path = path
        self.metadata = metadata
        self.sha256 = sha256 or file_sha256(path)
        self.model_id = f"{metadata.network}-{self.sha256[:12]}"
        try:
            self._session = ort.InferenceSession(str(path), sess_options=session_options(),
                                                 providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types for a corrupt file
            raise UserError(f"{where}: not a loadable ONNX model ({str(exc).splitlines()[0]})") from None

        inputs = {i.name: i for i in self._session.get_inputs()}
        outputs = {o.name: o for o in self._session.get_outputs()}
        width = metadata.input_width
        if len(inputs) != 1 or metadata.input_name not in inputs:
            raise UserError(f"{where}: the graph's inputs {sorted(inputs)} are not the one input "
                            f"'{metadata.input_name}' its metadata names")
        if metadata.output_name not in outputs:
            raise UserError(f"{where}: the graph has no output '{metadata.output_name}' "
                            f"(outputs: {sorted(outputs)})")
        shape = inputs[metadata.input_name].shape
        if len(shape) != 2 or (isinstance(shape[1], int) and shape[1] != width):
            raise UserError(f"{where}: input '{metadata.input_name}' has shape {shape}, but the metadata "
                            f"asks for [N, {width}] ({metadata.taps} taps x {len(metadata.features)} "
                            f"features)")
        if inputs[metadata.input_name].type != "tensor(float)":
            raise UserError(f"{where}: input '{metadata.input_name}' is {inputs[metadata.input_name].type}, "
                            f"expected tensor(float)")

        self._input = np.zeros((1, width), dtype=np.float32)
        self._output = np.zeros((1, 1), dtype=np.float32)
        self._binding = self._session.io_binding()
        self._binding.bind_ortvalue_input(metadata.input_name, ort.OrtValue.ortvalue_from_numpy(self._input))
        self._binding.bind_ortvalue_output(metadata.output_name, ort.OrtValue.ortvalue_from_numpy(self._output))
        self._row = self._input[0]
        # The public run_with_iobinding re-checks WebGPU graph capture on every call (about 1.3 µs);
        # on the CPU provider it then calls the C++ session's method with the same arguments, which
        # is what we bind here when this onnxruntime exposes it (tests check both give the same ê).
        c_session = getattr(self._session, "_sess", None)
        c_binding = getattr(self._binding, "_iobinding", None)
        if c_session is not None and c_binding is not None and hasattr(c_session, "run_with_iobinding"):
            self._run = partial(c_session.run_with_iobinding, c_binding, None)
        else:  # pragma: no cover - other onnxruntime layouts
            self._run = partial(self._session.run_with_iobinding, self._binding)
        try:
            self._session.run_with_iobinding(self._binding)
            self._run()
        except Exception as exc:
            raise UserError(f"{where}: the model does not run on a [1, {width}] input "
                            f"({str(exc).splitlines()[0]})") from None

    def predict(self, x: np.ndarray) -> float:
        """ê(t+τ) for one tap-major feature vector of length taps·features (SI units)."""
        np.copyto(self._row, x)
        self._run()
        return float(self._output[0, 0])

    def predict_public_api(self, x: np.ndarray) -> float:
        """The same prediction through onnxruntime's public `run` (reference for tests)."""
        feed = {self.metadata.input_name: np.asarray(x, dtype=np.float32).reshape(1, -1)}
        (out,) = self._session.run([self.metadata.output_name], feed)
        return float(out[0, 0])


def load_predictor(model_path: str | Path) -> tuple[OnnxPredictor, ModelMetadata]:
    """Read the metadata from the file itself, then open the predictor against it."""
    metadata = read_metadata(str(model_path))
    return OnnxPredictor(model_path, metadata), metadata
