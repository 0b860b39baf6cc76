"""The versioned telemetry record schema: encoding, version checks, documented columns."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from dbw_gateway.telemetry import schema


def test_encode_is_compact_json_with_the_envelope_intact():
    record = {"v": "1.0", "seq": 3, "session": "ab", "u2": 0.25, "mode": "PI"}
    payload = schema.encode(record)
    assert b" " not in payload
    assert json.loads(payload) == record


def test_non_finite_numbers_become_null_and_numpy_scalars_plain_numbers():
    record = {"v": "1.0", "seq": 0, "session": "s", "e_hat": math.nan, "u": math.inf,
              "angle": np.float32(0.5), "nested": {"x": -math.inf, "list": [np.float64(1.5), math.nan]}}
    decoded = json.loads(schema.encode(record))   # strict JSON: no NaN literal in the payload
    assert decoded["e_hat"] is None and decoded["u"] is None
    assert decoded["angle"] == 0.5
    assert decoded["nested"] == {"x": None, "list": [1.5, None]}


def test_decode_accepts_our_major_with_any_minor():
    for version in ("1.0", "1.7"):
        record = schema.decode(schema.encode({"v": version, "seq": 1, "session": "x", "u": 0.1}))
        assert record["u"] == 0.1


@pytest.mark.parametrize("version", ["2.0", "0.9", "10.1"])
def test_decode_refuses_an_unknown_major(version):
    with pytest.raises(schema.UnknownMajorVersion) as info:
        schema.decode(schema.encode({"v": version, "seq": 0, "session": "x"}))
    assert info.value.version == version
    assert version in str(info.value) and "1.x" in str(info.value)


@pytest.mark.parametrize("payload, words", [
    (b"not json", "not JSON"),
    (b"[1, 2]", "not an object"),
    (b'{"seq": 0, "session": "x"}', "no schema version"),
    (b'{"v": "one", "seq": 0, "session": "x"}', "major.minor"),
    (b'{"v": "1.0", "session": "x"}', "seq"),
    (b'{"v": "1.0", "seq": 0}', "session"),
])
def test_decode_rejects_malformed_payloads_with_a_reason(payload, words):
    with pytest.raises(schema.SchemaError) as info:
        schema.decode(payload)
    assert not isinstance(info.value, schema.UnknownMajorVersion)
    assert words in str(info.value)


def test_documented_columns_start_with_the_envelope_and_cover_the_contract():
    for leaf in ("cycle", "status"):
        columns = schema.columns_for(leaf)
        assert columns[:3] == schema.ENVELOPE_FIELDS
        assert len(set(columns)) == len(columns)
    # the fields docs/ARCHITECTURE.md promises for a cycle record
    assert set(schema.CYCLE_FIELDS) >= {"v", "seq", "t", "u2", "e_hat", "u1", "u", "mode", "reason", "angle",
                                         "torque", "speed", "yaw_rate_desired", "latency_s"}
    assert set(schema.STATUS_FIELDS) >= {"uptime_s", "frames_in", "frames_out", "frames_forwarded",
                                          "frames_bad", "drops", "passthrough", "model_id", "config"}
    assert schema.columns_for("other") == ()


def test_the_schema_document_names_every_field(repo):
    text = (repo / "docs" / "telemetry.md").read_text()
    for field in set(schema.CYCLE_FIELDS) | set(schema.STATUS_FIELDS):
        assert f"`{field}`" in text, field
    assert schema.SCHEMA_VERSION in text
