"""Metric and statistics functions on synthetic signals with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from shs_runtime.eval import metrics as mt
from shs_runtime.eval import stats as st


def test_level_sustained_interval_and_spread() -> None:
    rng = np.random.default_rng(0)
    ok = 41.0 + rng.normal(0, 0.5, 500)
    assert mt.level_sustained(ok, 40, 50).sustained
    assert not mt.level_sustained(ok - 2.0, 40, 50).sustained  # mean below the level
    assert not mt.level_sustained(ok + 10.0, 40, 50).sustained  # mean at/above the next level
    noisy = 45.0 + rng.normal(0, 8.0, 500)  # std 8 > max(2, 0.15 * 45 = 6.75)
    assert not mt.level_sustained(noisy, 40, 50).sustained
    assert mt.level_sustained(ok - 2.0, 40, 50, lower_tolerance=2.5).sustained
    assert mt.std_limit(5.0) == 2.0 and mt.std_limit(40.0) == pytest.approx(6.0)


def test_usable_and_contiguous() -> None:
    levels = [0, 10, 20, 30, 40]
    sus = np.array([[1, 1, 1, 0, 1], [1, 1, 0, 0, 1], [1, 0, 1, 0, 1]], dtype=bool)
    usable = mt.usable_levels(sus)
    assert usable.tolist() == [True, True, True, False, True]
    assert mt.contiguous_usable(levels, usable) == 20
    assert mt.contiguous_usable(levels, np.zeros(5, bool)) is None


def test_max_sustained_force() -> None:
    t = np.arange(0, 5, 0.02)
    f = np.where(t < 2.5, 30.0, 60.0)
    assert mt.max_sustained_force(t, f) == pytest.approx(60.0)
    assert mt.max_sustained_force(t[:10], f[:10]) == 0.0  # shorter than one second


def test_rms_errors() -> None:
    f = np.array([10.0, 12.0, 8.0, 10.0])
    assert mt.rms_force_error(f, np.full(4, 10.0)) == pytest.approx(np.sqrt(2.0))
    n = np.array([-1.0, 0.0, 0.0])
    e = np.array([[0.5, 0.03, 0.04]] * 10)  # normal part ignored, tangential 5 cm
    assert mt.rms_tangential_error(e, n) == pytest.approx(0.05)


def test_wobble_and_speed() -> None:
    period = 2.0
    t = np.arange(0, 4 * period, 0.01)
    w = 2 * np.pi / period
    base = np.column_stack([0.1 * np.sin(w * t), 0.05 * np.sin(2 * w * t), np.zeros_like(t)])
    starts = [0.0, period, 2 * period]
    assert mt.shoulder_wobble(t, base, starts, period) == pytest.approx(0.0, abs=1e-9)
    # A constant offset per cycle of +-1 cm along z: wobble = RMS deviation from the mean.
    off = np.where((t // period) % 2 == 0, 0.01, -0.01)
    p = base + np.column_stack([0 * t, 0 * t, off])
    assert mt.shoulder_wobble(t, p, [0.0, period, 2 * period, 3 * period - 1e-9], period) == pytest.approx(
        0.01, rel=0.05
    )
    assert np.isnan(mt.shoulder_wobble(t, base, starts[:2], period))  # needs >= 3 cycles
    line = np.column_stack([0.2 * t, 0 * t, 0 * t])
    assert mt.rms_speed(t, line) == pytest.approx(0.2)


def test_stable_contact_window_and_success() -> None:
    t = np.arange(0, 3, 0.02)
    c = (t >= 0.5) & ~((t > 1.5) & (t < 1.55))  # a 0.04 s blip does not end the window
    win = mt.stable_contact_window(t, c)
    assert win is not None
    a, b = win
    assert t[a] == pytest.approx(0.6, abs=0.021) and b == t.size
    f = np.where(c, 20.0, 0.0)
    assert 0.95 < mt.hold_ratio(c, f, win) < 1.0
    c2 = (t >= 0.5) & (t < 1.5)
    _, b2 = mt.stable_contact_window(t, c2)  # type: ignore[misc]
    assert t[b2 - 1] < 1.5 and t[b2] >= 1.5
    ep = mt.episode_success(t, c, f, np.full(t.size, 20.0), np.zeros((t.size, 3)), False)
    assert ep.success and ep.has_window
    assert not mt.episode_success(t, c, f, np.full(t.size, 35.0), np.zeros((t.size, 3)), False).success
    assert not mt.episode_success(t, c, f, np.full(t.size, 20.0), np.zeros((t.size, 3)), True).success
    assert mt.stable_contact_window(t, np.zeros(t.size, bool)) is None


def test_d_med() -> None:
    assert mt.d_med(np.ones(18), np.zeros(18)) == pytest.approx(np.sqrt(18))


def test_hedges_g_and_tests() -> None:
    a = np.array([5.0, 6.0, 7.0, 8.0])
    b = np.array([1.0, 2.0, 3.0, 4.0])
    # d = 4 / sd(1.29) = 3.098; J = 1 - 3 / (4 * 8 - 9) = 0.8696
    assert st.hedges_g(a, b) == pytest.approx(3.0984 * 0.86957, rel=1e-3)
    assert st.hedges_g(b, a) < 0
    assert st.mann_whitney(a, b) == pytest.approx(0.02857, rel=1e-3)  # exact, n = 4 + 4, all separated
    assert np.isnan(st.hedges_g(a[:1], b))
    d = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    assert st.paired_wilcoxon(d + 1.0, np.zeros(6)) == pytest.approx(0.03125)
    ci = st.bootstrap_ci(a, b, paired=True)
    assert ci.estimate == pytest.approx(4.0) and ci.low == pytest.approx(4.0) and ci.high == pytest.approx(4.0)
    ci2 = st.bootstrap_ci(np.random.default_rng(1).normal(3.0, 1.0, 200))
    assert ci2.low < 3.0 < ci2.high
