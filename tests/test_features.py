"""Tapped delay line: layout, timing policy (jitter, missed cycles, gaps), no per-cycle allocation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbw_gateway.features import MAX_FILLED_TAPS, FeatureBuffer

T = 0.05


def buffer(taps: int = 3, width: int = 2) -> FeatureBuffer:
    return FeatureBuffer(tuple(f"f{i}" for i in range(width)), taps, T)


def test_tap_major_newest_first_layout():
    buf = buffer(taps=3)
    assert not buf.push([1.0, 10.0], 0.0)
    assert not buf.push([2.0, 20.0], T)
    assert buf.push([3.0, 30.0], 2 * T)
    np.testing.assert_array_equal(buf.vector, np.array([3, 30, 2, 20, 1, 10], dtype=np.float32))
    assert buf.vector.dtype == np.float32 and buf.vector.flags["C_CONTIGUOUS"]
    buf.push([4.0, 40.0], 3 * T)
    np.testing.assert_array_equal(buf.vector, [4, 40, 3, 30, 2, 20])
    np.testing.assert_array_equal(buf.latest, [4, 40])


def test_ring_wraps_many_times():
    buf = buffer(taps=4, width=1)
    for k in range(50):
        buf.push([float(k)], k * T)
    np.testing.assert_array_equal(buf.vector, [49, 48, 47, 46])


def test_jitter_within_half_a_period_shifts_one_tap():
    buf = buffer(taps=3, width=1)
    for k, t in enumerate([0.0, 0.074, 0.101, 0.127]):   # dt 1.48 T, 0.54 T, 0.52 T
        buf.push([float(k)], t)
    np.testing.assert_array_equal(buf.vector, [3, 2, 1])


def test_early_frame_replaces_newest_tap_and_keeps_its_time():
    buf = buffer(taps=3, width=1)
    buf.push([1.0], 0.0)
    buf.push([2.0], T)
    buf.push([3.0], 2 * T)
    buf.push([3.5], 2 * T + 0.02)        # 0.4 T later: replaces the newest tap
    np.testing.assert_array_equal(buf.vector, [3.5, 2, 1])
    buf.push([4.0], 2 * T + 0.04)        # 0.8 T after the tap's own time: shifts
    np.testing.assert_array_equal(buf.vector, [4, 3.5, 2])


def test_one_missed_cycle_is_interpolated():
    buf = buffer(taps=4, width=2)
    buf.push([0.0, 0.0], 0.0)
    buf.push([1.0, -1.0], T)
    buf.push([3.0, -3.0], 3 * T)         # the frame at 2T was missed → filled with (1+3)/2
    assert buf.samples == 4 and buf.ready
    np.testing.assert_allclose(buf.vector, [3, -3, 2, -2, 1, -1, 0, 0])


def test_two_missed_cycles_are_interpolated():
    buf = buffer(taps=5, width=1)
    buf.push([0.0], 0.0)
    buf.push([3.0], 3 * T)
    np.testing.assert_allclose(buf.latest, [3.0])
    assert buf.samples == 4
    buf.push([4.0], 4 * T)
    np.testing.assert_allclose(buf.vector, [4, 3, 2, 1, 0], atol=1e-6)


def test_longer_gap_resets_and_warms_up_again():
    buf = buffer(taps=3, width=1)
    for k in range(3):
        buf.push([float(k)], k * T)
    assert buf.ready
    gap = (2 + MAX_FILLED_TAPS + 1) * T          # three missed cycles
    assert not buf.push([9.0], 2 * T + gap)
    assert buf.samples == 1
    buf.push([10.0], 3 * T + gap)
    assert buf.push([11.0], 4 * T + gap)
    np.testing.assert_array_equal(buf.vector, [11, 10, 9])


def test_time_going_backwards_resets():
    buf = buffer(taps=2, width=1)
    buf.push([1.0], 1.0)
    buf.push([2.0], 1.0 + T)
    assert buf.ready
    assert not buf.push([3.0], 0.5)
    assert buf.samples == 1


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_value_resets(bad):
    buf = buffer(taps=2, width=2)
    buf.push([1.0, 1.0], 0.0)
    buf.push([2.0, 2.0], T)
    assert buf.ready
    assert not buf.push([bad, 0.0], 2 * T)
    assert buf.samples == 0 and not buf.ready


def test_explicit_reset():
    buf = buffer(taps=1, width=1)
    assert buf.push([1.0], 0.0)
    buf.reset()
    assert not buf.ready
    assert buf.push([2.0], 5.0)


def test_wrong_width_is_an_error():
    with pytest.raises(ValueError):
        buffer(width=2).push([1.0], 0.0)


@pytest.mark.parametrize("taps,period", [(0, T), (3, 0.0), (3, math.nan)])
def test_bad_construction(taps, period):
    with pytest.raises(ValueError):
        FeatureBuffer(("a",), taps, period)


def test_push_does_not_allocate_new_arrays():
    buf = buffer(taps=8, width=3)
    first = buf.vector
    ring = buf._ring
    for k in range(20):
        buf.push([k, k, k], k * T)
    assert buf._ring is ring
    assert np.shares_memory(buf.vector, ring) and np.shares_memory(first, ring)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3, allow_nan=False, width=32), min_size=1, max_size=40),
       st.integers(1, 6))
def test_property_regular_pushes_hold_the_last_taps(samples, taps):
    buf = FeatureBuffer(("x",), taps, T)
    for k, v in enumerate(samples):
        ready = buf.push([v], k * T)
        assert ready == (k + 1 >= taps)
    if len(samples) >= taps:
        want = np.array(samples[::-1][:taps], dtype=np.float32)
        np.testing.assert_array_equal(buf.vector, want)


def test_same_timestamp_replaces_and_keeps_ready():
    buf = buffer(taps=2, width=1)
    buf.push([1.0], 0.0)
    assert buf.push([2.0], T)
    assert buf.push([2.5], T)             # the same time again: a duplicate, not time going backwards
    np.testing.assert_array_equal(buf.vector, [2.5, 1.0])
    assert buf.samples == 2               # saturates at taps
    for k in range(2, 6):
        buf.push([float(k)], k * T)
    assert buf.samples == 2
