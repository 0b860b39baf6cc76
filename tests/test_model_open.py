"""open_model reads the model file once: the sha256, the metadata and the session come from those bytes.

Why: hashing a file and then letting onnxruntime open it again by path runs whatever was swapped in
between, unverified (issue: the model is sha-checked, then opened again by path). These tests swap the
file at the moment onnxruntime builds the session, on real onnxruntime sessions.
"""

from __future__ import annotations

import hashlib
import os
import time

import numpy as np
import onnxruntime as ort
import pytest

from dbw_gateway import predictor
from dbw_gateway.errors import UserError
from dbw_gateway.predictor import MAX_MODEL_BYTES, OnnxPredictor, load_predictor, open_model
from tests.onnx_models import linear_model, make_metadata

META = make_metadata(features=("error_in",), taps=2)
X = np.array([1.0, 2.0], dtype=np.float32)


def two_models(tmp_path):
    """The checked model A (ê = x0) at `path`, and a different model B (ê = 100·x1) beside it."""
    path = linear_model(tmp_path / "model.onnx", META, [1.0, 0.0])
    other = linear_model(tmp_path / "other.onnx", META, [0.0, 100.0])
    return path, path.read_bytes(), other.read_bytes()


def swap_during_load(monkeypatch, path, replacement: bytes) -> list[object]:
    """Replace the file on disk just as onnxruntime is asked for the session; record what it was given."""
    real = ort.InferenceSession
    given: list[object] = []

    def swapping(source, *args, **kwargs):
        given.append(source)
        path.write_bytes(replacement)
        return real(source, *args, **kwargs)

    monkeypatch.setattr(predictor.ort, "InferenceSession", swapping)
    return given


def run(session: ort.InferenceSession) -> float:
    (out,) = session.run([META.output_name], {META.input_name: X[None, :]})
    return float(out[0, 0])


def test_a_file_swapped_after_the_hash_does_not_run(tmp_path, monkeypatch):
    path, checked_bytes, swapped_bytes = two_models(tmp_path)
    pin = hashlib.sha256(checked_bytes).hexdigest()
    given = swap_during_load(monkeypatch, path, swapped_bytes)
    checked = open_model(path, pinned_sha256=pin)
    assert path.read_bytes() == swapped_bytes                   # the swap really happened
    assert given == [checked_bytes]                            # the session came from the hashed bytes
    assert checked.sha256 == pin
    assert run(checked.session) == pytest.approx(1.0)          # model A's answer, not B's 200
    pred = OnnxPredictor(path, checked.metadata, checked.sha256, session=checked.session)
    assert pred.predict(X) == pytest.approx(1.0)


def test_the_swapped_file_is_refused_at_the_next_load(tmp_path, monkeypatch):
    path, checked_bytes, swapped_bytes = two_models(tmp_path)
    pin = hashlib.sha256(checked_bytes).hexdigest()
    swap_during_load(monkeypatch, path, swapped_bytes)
    open_model(path, pinned_sha256=pin)
    monkeypatch.undo()
    with pytest.raises(UserError, match="sha256 mismatch") as info:
        open_model(path, pinned_sha256=pin)                    # a reload sees B and refuses it
    assert hashlib.sha256(swapped_bytes).hexdigest() in str(info.value)


def test_unpinned_the_sha_names_the_bytes_that_run(tmp_path, monkeypatch):
    path, checked_bytes, swapped_bytes = two_models(tmp_path)
    swap_during_load(monkeypatch, path, swapped_bytes)
    pred, _ = load_predictor(path)
    assert pred.sha256 == hashlib.sha256(checked_bytes).hexdigest()   # the model id is A's
    assert pred.predict(X) == pytest.approx(1.0)


def test_a_session_without_its_sha_is_refused(tmp_path):
    path, _, _ = two_models(tmp_path)
    checked = open_model(path)
    with pytest.raises(ValueError, match="sha256"):
        OnnxPredictor(path, checked.metadata, session=checked.session)


def test_size_cap(tmp_path):
    big = tmp_path / "big.onnx"
    with open(big, "wb") as handle:
        handle.truncate(MAX_MODEL_BYTES + 1)                   # sparse: no disk, all zeros
    with pytest.raises(UserError) as info:
        open_model(big, config_file=tmp_path / "gw.yaml")
    message = str(info.value)
    assert f"larger than {MAX_MODEL_BYTES} bytes" in message and "model.path" in message
    assert "\n" not in message


def test_not_a_regular_file_is_refused_at_once(tmp_path):
    fifo = tmp_path / "model.fifo"
    os.mkfifo(fifo)                                            # no writer: a blocking open would hang
    started = time.monotonic()
    with pytest.raises(UserError, match="not a regular file"):
        open_model(fifo)
    assert time.monotonic() - started < 1.0
    with pytest.raises(UserError, match="not a regular file"):
        open_model(tmp_path)                                   # a directory
    with pytest.raises(UserError, match="not a regular file"):
        open_model("/dev/zero")                                # endless

