"""The TDNN on the control path: one onnxruntime session, one thread, preallocated input and output.

Why IO binding: the input and output numpy arrays are bound to the session once (onnxruntime shares
their memory on the CPU), so a prediction is one copy of the feature vector into the bound input and
one `run_with_iobinding` call: no per-cycle allocation, about 2.5-4 µs on an (8, 6) MLP with 24 inputs
against about 6 µs for `session.run` (tests/bench/bench_cycle.py). One intra-op and one inter-op
thread with sequential execution: a small MLP gains nothing from threads and the control loop must
not compete with a thread pool for the CPU.
"""

from __future__ import annotations

import hashlib
import os
import stat
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np
import onnxruntime as ort

from .errors import UserError
from .model_meta import METADATA_KEY, ModelMetadata


def session_options() -> ort.SessionOptions:
    """The control path's session options: single-threaded, sequential, fully optimised graph."""
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return options


@dataclass(frozen=True)
class CheckedModel:
    """An ONNX file that passed every check, with the session the predictor will run."""

    path: Path
    sha256: str                    # the file's actual sha256
    metadata: ModelMetadata
    session: ort.InferenceSession


# A control-path TDNN is tens of kB (the default is 32 kB; the largest sweep network well under 1 MB)
# and one CPU thread must run it in a fraction of a 10 ms cycle, so no usable model comes near this.
# The cap bounds what a wrong model.path (a log, a dataset, /dev/zero) costs a start or a reload: the
# file is read into memory once, whole, and both the hash and the session come from those bytes.
MAX_MODEL_BYTES = 16 * 1024 * 1024


def read_model_bytes(path: Path, where: str) -> bytes:
    """The model file's bytes, read once through one open handle: at most MAX_MODEL_BYTES, a regular file.

    Why one read: the sha256 check and the onnxruntime session must see the same bytes. Hashing the
    file and then letting onnxruntime open it again by path would run whatever was swapped in between.
    """
    try:
        # O_NONBLOCK: a FIFO at model.path must not block the open until some writer appears.
        with os.fdopen(os.open(path, os.O_RDONLY | os.O_NONBLOCK), "rb") as handle:
            if not stat.S_ISREG(os.fstat(handle.fileno()).st_mode):
                raise UserError(f"{where}: {path} is not a regular file")
            raw = handle.read(MAX_MODEL_BYTES + 1)   # never more: the path may be a huge or endless file
    except FileNotFoundError:
        raise UserError(f"{where}: model file not found: {path}") from None
    except IsADirectoryError:   # os.fdopen refuses a directory before fstat could
        raise UserError(f"{where}: {path} is not a regular file") from None
    except OSError as exc:
        raise UserError(f"{where}: cannot read model file {path}: {exc.strerror}") from None
    if len(raw) > MAX_MODEL_BYTES:
        raise UserError(f"{where}: {path} is larger than {MAX_MODEL_BYTES} bytes; not a gateway model")
    return raw


def open_model(model_path: str | Path, *, metadata: ModelMetadata | None = None,
               pinned_sha256: str | None = None, config_file: Path | None = None) -> CheckedModel:
    """Open the ONNX file once, the way the gateway runs it, and check it against its metadata.

    The one place the graph is checked (config validation, `check`, start and reload all come here):
    file present and at most MAX_MODEL_BYTES, sha256 as pinned, loadable, metadata present (read from
    the file unless the caller gives it), one float input [N, taps·features], the named output, and
    one sample gives (1, 1). The file is read once: the hash, the metadata and the session all come
    from those bytes (a model with external data files cannot load that way, and is refused).
    """
    path = Path(model_path)
    where = f"{config_file}: model.path" if config_file else str(path)
    raw = read_model_bytes(path, where)
    actual = hashlib.sha256(raw).hexdigest()
    if pinned_sha256 is not None and actual != pinned_sha256:
        raise UserError(f"{path}: sha256 mismatch: file has {actual}, model.sha256 in "
                        f"{config_file or 'the config'} pins {pinned_sha256}")
    try:
        session = ort.InferenceSession(raw, sess_options=session_options(),
                                       providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types for a corrupt file
        raise UserError(f"{path}: not a loadable ONNX model ({str(exc).splitlines()[0]})") from None
    del raw                    # the session holds its own copy of the graph
    if metadata is None:
        props = session.get_modelmeta().custom_metadata_map
        if METADATA_KEY not in props:
            raise UserError(f"{path}: ONNX metadata lacks '{METADATA_KEY}' (not a dbw-gateway model)")
        metadata = ModelMetadata.from_json(props[METADATA_KEY], str(path))
    _check_graph(path, session, metadata)
    return CheckedModel(path=path, sha256=actual, metadata=metadata, session=session)


def _check_graph(path: Path, session: ort.InferenceSession, meta: ModelMetadata) -> None:
    inputs = {i.name: i for i in session.get_inputs()}
    outputs = {o.name: o for o in session.get_outputs()}
    if meta.input_name not in inputs or len(inputs) != 1:
        raise UserError(f"{path}: the graph's inputs {sorted(inputs)} are not the one input "
                        f"'{meta.input_name}' its metadata names")
    if meta.output_name not in outputs:
        raise UserError(f"{path}: the graph has no output '{meta.output_name}' (outputs: {sorted(outputs)})")
    graph_input = inputs[meta.input_name]
    shape = graph_input.shape
    if len(shape) != 2:
        raise UserError(f"{path}: input '{meta.input_name}' has shape {shape}, expected [N, "
                        f"{meta.input_width}] (taps {meta.taps} x {len(meta.features)} features)")
    if isinstance(shape[1], int) and shape[1] != meta.input_width:
        raise UserError(f"{path}: input '{meta.input_name}' has width {shape[1]}, but the metadata's "
                        f"{meta.taps} taps x {len(meta.features)} features = {meta.input_width}")
    if graph_input.type != "tensor(float)":
        raise UserError(f"{path}: input '{meta.input_name}' is {graph_input.type}, expected tensor(float)")
    probe = np.zeros((1, meta.input_width), dtype=np.float32)
    try:
        (out,) = session.run([meta.output_name], {meta.input_name: probe})
    except Exception as exc:
        raise UserError(f"{path}: the model does not run on a [1, {meta.input_width}] input "
                        f"({str(exc).splitlines()[0]})") from None
    if np.asarray(out).shape != (1, 1):
        raise UserError(f"{path}: output '{meta.output_name}' has shape {np.asarray(out).shape} for one "
                        f"sample, expected (1, 1)")


class OnnxPredictor:
    """ê(t+τ) from the tapped feature vector, in rad."""

    def __init__(self, model_path: str | Path, metadata: ModelMetadata, sha256: str | None = None, *,
                 session: ort.InferenceSession | None = None):
        """`session`/`sha256`: from `open_model` when the caller has just checked the file (config
        validation); without them the file is opened and checked here."""
        path = Path(model_path)
        if session is None:
            checked = open_model(path, metadata=metadata)
            session, sha256 = checked.session, checked.sha256
        elif sha256 is None:   # hashing the path now could name a file other than the session's
            raise ValueError("OnnxPredictor: a session from open_model comes with that file's sha256")
        self.path = path
        self.metadata = metadata
        self.sha256 = sha256
        self.model_id = f"{metadata.network}-{self.sha256[:12]}"
        self._session = session
        where = str(path)
        width = metadata.input_width

        self._input = np.zeros((1, width), dtype=np.float32)
        self._output = np.zeros((1, 1), dtype=np.float32)
        self._binding = self._session.io_binding()
        self._binding.bind_ortvalue_input(metadata.input_name, ort.OrtValue.ortvalue_from_numpy(self._input))
        self._binding.bind_ortvalue_output(metadata.output_name, ort.OrtValue.ortvalue_from_numpy(self._output))
        self._row = self._input[0]
        self._e_hat = self._output.item      # the one float32 as a Python float (no numpy scalar)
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
        return self._e_hat()


def load_predictor(model_path: str | Path) -> tuple[OnnxPredictor, ModelMetadata]:
    """Check the file against the metadata it carries, then run the predictor on that session."""
    checked = open_model(model_path)
    return OnnxPredictor(checked.path, checked.metadata, checked.sha256, session=checked.session), checked.metadata
