"""The record's encoding: every float64 (and float32) reads back bit-identical; NaN and infinity too."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from hal.record.schema import decode_state, dumps, encode_state, loads, plain
from hal.sim.backend import SimBackend


def same(a: float, b: float) -> bool:
    """Bit-identical, except that any NaN equals any NaN (JSON has one NaN)."""
    return (math.isnan(a) and math.isnan(b)) or np.float64(a).tobytes() == np.float64(b).tobytes()


@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1, max_size=40))
def test_any_float_list_round_trips_bit_for_bit(values):
    back = loads(dumps({"tick": 0, "t": 0.0, "v": values, "nested": [values, values]}))
    for got in (back["v"], *back["nested"]):
        assert all(same(a, b) for a, b in zip(got, values, strict=True))


def test_random_bit_patterns_round_trip():
    rng = np.random.default_rng(0)
    x = np.frombuffer(rng.integers(0, 2**63, 50_000, dtype=np.int64).tobytes(), dtype=np.float64)
    x = x[np.isfinite(x)]
    assert np.array(loads(dumps({"v": x.tolist()}))["v"]).tobytes() == x.tobytes()


def test_a_non_finite_state_is_recorded_as_such():
    sim = SimBackend()
    sim.open()
    s = sim.read()
    bad = s.with_fields(q=np.where(np.arange(29) == 5, np.nan, s.q), imu_acc=np.array([np.inf, 0.0, -np.inf]))
    data = dumps(encode_state(7, 0.035, bad))
    assert b"NaN" in data and b"Infinity" in data  # orjson would have written null
    back = decode_state(loads(data))
    assert np.isnan(back.q[5]) and back.imu_acc.tolist() == [np.inf, 0.0, -np.inf]
    assert back.q[:5].tobytes() == s.q[:5].tobytes()


def test_float32_arrays_are_written_as_float32_decimals():
    a = np.random.default_rng(1).standard_normal(1000).astype(np.float32)
    text = dumps({"a": plain(a)})
    assert np.array_equal(np.array(loads(text)["a"], dtype=np.float32), a)
    assert len(text) < 12 * a.size  # ~9 significant digits, not the 17 of the float64 expansion
