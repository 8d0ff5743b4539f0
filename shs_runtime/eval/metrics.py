"""The paper's evaluation metrics (Sec. IV-C), as pure functions of recorded signals.

Signals are sampled at the control rate; `t` is time [s], forces are normal-force magnitudes
[N] (pushing on the surface is positive), positions are in {H} [m].

- Experiment 1: `level_sustained` (mean measured force between the level and the next, with
  std <= max(2 N, 0.15 mean)), `usable_levels` (sustained in >= 2 of 3 trials),
  `contiguous_usable` (the sustainable force range), `max_sustained_force` (highest mean over
  a one-second window meeting the std criterion).
- Experiment 2: `rms_force_error` (e_f), `rms_tangential_error` (e_tan), `shoulder_wobble`
  (RMS deviation from the cycle-aligned mean over >= 3 complete cycles), `rms_speed`.
- Simulation episode criteria: `stable_contact_window`, `hold_ratio`, `episode_success`.
- `d_med`: distance of a WBKR reference from the Generic (medoid) reference.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


# ---------------------------------------------------------------------------------------
# Experiment 1
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LevelResult:
    """One force level of one trial."""

    level: float
    """Target force [N]."""
    mean: float
    """Mean measured normal force in the level's steady window [N]."""
    std: float
    """Its standard deviation [N]."""
    sustained: bool


def std_limit(mean: float) -> float:
    """The paper's spread limit max(2 N, 0.15 f_mean) [N]."""
    return max(2.0, 0.15 * abs(mean))


def level_sustained(force: FloatArray, level: float, next_level: float, lower_tolerance: float = 0.0) -> LevelResult:
    """Is `level` sustained by the measured forces of its steady window?

    Sustained: ``level - lower_tolerance <= mean < next_level`` and
    ``std <= max(2 N, 0.15 mean)``. The paper's definition is ``lower_tolerance = 0``.
    """
    f = np.asarray(force, dtype=float)
    if f.size == 0:
        return LevelResult(level=level, mean=float("nan"), std=float("nan"), sustained=False)
    mean, std = float(f.mean()), float(f.std())
    ok = (level - lower_tolerance) <= mean < next_level and std <= std_limit(mean)
    return LevelResult(level=level, mean=mean, std=std, sustained=bool(ok))


def usable_levels(sustained: NDArray[np.bool_], min_trials: int = 2) -> NDArray[np.bool_]:
    """Per level: sustained in at least `min_trials` trials. `sustained` is (trials, levels)."""
    s = np.asarray(sustained, dtype=bool)
    return np.asarray(s.sum(axis=0) >= min_trials)


def contiguous_usable(levels: Sequence[float], usable: NDArray[np.bool_]) -> float | None:
    """Highest level of the contiguous usable run starting at the first level [N].

    None when the first level is not usable. E.g. levels 0..80, usable up to 60 -> 60.
    """
    best = None
    for lv, ok in zip(levels, usable, strict=True):
        if not ok:
            break
        best = float(lv)
    return best


def max_sustained_force(t: FloatArray, force: FloatArray, window: float = 1.0) -> float:
    """Highest mean force over any `window`-second span whose std meets the paper's limit [N].

    0 when no window qualifies (or the signal is shorter than the window).
    """
    t = np.asarray(t, dtype=float)
    f = np.asarray(force, dtype=float)
    if t.size < 2:
        return 0.0
    dt = float(np.median(np.diff(t)))
    n = max(round(window / dt), 2)
    if f.size < n:
        return 0.0
    c1 = np.concatenate([[0.0], np.cumsum(f)])
    c2 = np.concatenate([[0.0], np.cumsum(f * f)])
    s1 = c1[n:] - c1[:-n]
    s2 = c2[n:] - c2[:-n]
    mean = s1 / n
    std = np.sqrt(np.maximum(s2 / n - mean * mean, 0.0))
    ok = std <= np.maximum(2.0, 0.15 * np.abs(mean))
    return float(mean[ok].max()) if np.any(ok) else 0.0


# ---------------------------------------------------------------------------------------
# Experiment 2
# ---------------------------------------------------------------------------------------
def rms_force_error(force: FloatArray, target: FloatArray) -> float:
    """e_f = sqrt(mean((f_n - f_n*)^2)) over the steady-state samples [N]."""
    e = np.asarray(force, dtype=float) - np.asarray(target, dtype=float)
    return float(np.sqrt(np.mean(e * e))) if e.size else float("nan")


def tangential(e_p: FloatArray, normal: FloatArray) -> FloatArray:
    """Tangential part e - (n^T e) n of position errors (N, 3)."""
    e = np.atleast_2d(np.asarray(e_p, dtype=float))
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    return np.asarray(e - np.outer(e @ n, n))


def rms_tangential_error(e_p: FloatArray, normal: FloatArray) -> float:
    """e_tan = sqrt(mean(||e_p - (n^T e_p) n||^2)) [m]."""
    et = tangential(e_p, normal)
    return float(np.sqrt(np.mean(np.sum(et * et, axis=1)))) if et.size else float("nan")


def cycle_aligned(
    t: FloatArray, x: FloatArray, cycle_starts: Sequence[float], period: float, n_phase: int = 100
) -> FloatArray:
    """Resample each complete cycle of `x` (N, d) on a common phase grid -> (cycles, n_phase, d)."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    phase = np.arange(n_phase) / n_phase * period
    out = []
    for t0 in cycle_starts:
        tq = t0 + phase
        if tq[0] < t[0] or tq[-1] > t[-1]:
            continue
        out.append(np.column_stack([np.interp(tq, t, x[:, k]) for k in range(x.shape[1])]))
    return np.asarray(out)


def shoulder_wobble(t: FloatArray, p: FloatArray, cycle_starts: Sequence[float], period: float) -> float:
    """RMS deviation of positions `p` (N, 3) from their cycle-aligned mean [m].

    Needs at least three complete cycles (NaN otherwise, as the paper requires >= 3).
    """
    cyc = cycle_aligned(t, p, cycle_starts, period)
    if cyc.shape[0] < 3:
        return float("nan")
    dev = cyc - cyc.mean(axis=0, keepdims=True)
    return float(np.sqrt(np.mean(np.sum(dev * dev, axis=2))))


def rms_speed(t: FloatArray, p: FloatArray) -> float:
    """RMS linear speed of positions `p` (N, 3) [m/s] (finite differences)."""
    t = np.asarray(t, dtype=float)
    p = np.asarray(p, dtype=float)
    if t.size < 2:
        return float("nan")
    v = np.diff(p, axis=0) / np.diff(t)[:, None]
    return float(np.sqrt(np.mean(np.sum(v * v, axis=1))))


# ---------------------------------------------------------------------------------------
# simulation episode criteria
# ---------------------------------------------------------------------------------------
def stable_contact_window(
    t: FloatArray, contact: BoolArray, onset: float = 0.1, break_after: float = 0.1
) -> tuple[int, int] | None:
    """[start, end) sample indices of the stable-contact window, or None.

    It begins after `onset` seconds of continuous contact and ends when contact breaks, i.e.
    has been lost for longer than `break_after` seconds (a shorter loss is counted by
    `hold_ratio` instead of ending the window); otherwise at the end of the signal.
    """
    t = np.asarray(t, dtype=float)
    c = np.asarray(contact, dtype=bool)
    start = None
    run_t0 = None
    for i in range(c.size):
        if c[i]:
            run_t0 = t[i] if run_t0 is None else run_t0
            if t[i] - run_t0 >= onset - 1e-9:
                start = i
                break
        else:
            run_t0 = None
    if start is None:
        return None
    lost_t0 = None
    for i in range(start, c.size):
        if c[i]:
            lost_t0 = None
        else:
            lost_t0 = t[i] if lost_t0 is None else lost_t0
            if t[i] - lost_t0 > break_after:
                j = i
                while j > start and not c[j - 1]:
                    j -= 1
                return start, j
    return start, c.size


def hold_ratio(contact: BoolArray, force: FloatArray, window: tuple[int, int], min_force: float = 0.5) -> float:
    """Fraction of on-surface, non-zero-force samples within the window."""
    a, b = window
    if b <= a:
        return 0.0
    c = np.asarray(contact, dtype=bool)[a:b]
    f = np.asarray(force, dtype=float)[a:b]
    return float(np.mean(c & (f > min_force)))


@dataclass(frozen=True)
class EpisodeResult:
    """Simulation episode criteria."""

    has_window: bool
    hold_ratio: float
    position_mae: float
    """Mean position error in the window [m]."""
    force_mae: float
    """Normal-force mean absolute error in the window [N]."""
    success: bool


def episode_success(  # noqa: PLR0917 - the paper's criteria take these six signals
    t: FloatArray,
    contact: BoolArray,
    force: FloatArray,
    target_force: FloatArray,
    position_error: FloatArray,
    terminated_early: bool,
    *,
    max_position_error: float = 0.05,
    max_force_mae: float = 10.0,
) -> EpisodeResult:
    """Stable-contact window exists, mean position error <= 5 cm, force MAE <= 10 N in the
    window, and no early termination."""
    win = stable_contact_window(t, contact)
    if win is None:
        return EpisodeResult(
            has_window=False, hold_ratio=float("nan"), position_mae=float("nan"), force_mae=float("nan"), success=False
        )
    a, b = win
    e = np.asarray(position_error, dtype=float)[a:b]
    pos = float(np.mean(np.linalg.norm(e, axis=1))) if e.size else float("nan")
    fmae = float(np.mean(np.abs(np.asarray(force)[a:b] - np.asarray(target_force)[a:b])))
    hr = hold_ratio(contact, force, win)
    ok = pos <= max_position_error and fmae <= max_force_mae and not terminated_early
    return EpisodeResult(has_window=True, hold_ratio=hr, position_mae=pos, force_mae=fmae, success=bool(ok))


def d_med(k_star: FloatArray, k_med: FloatArray) -> float:
    """d_med = ||k* - k*_med||_2 in the 18-D WBKR space [m]."""
    return float(np.linalg.norm(np.asarray(k_star, dtype=float) - np.asarray(k_med, dtype=float)))


# ---------------------------------------------------------------------------------------
# Surface calibration
# ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlaneError:
    """A measured plane ``n . p + d = 0`` against the true one (both in {H})."""

    distance_m: float
    """d-hat error, measured minus true [m] (at the {H} origin)."""
    normal_deg: float
    """Angle between the measured and the true normals [deg]."""
    patch_m: float
    """Offset of the measured plane from the true one along the true normal, at the centre of
    the touched points (where the hands act) [m]; NaN without points."""


def plane_error(
    n_meas: FloatArray,
    d_meas: float,
    n_true: FloatArray,
    d_true: float,
    points: FloatArray | None = None,
) -> PlaneError:
    """How far a measured plane is from the true one (unit normals; `points` on the measured plane)."""
    nm = np.asarray(n_meas, dtype=float)
    nt = np.asarray(n_true, dtype=float)
    nm, nt = nm / np.linalg.norm(nm), nt / np.linalg.norm(nt)
    angle = float(np.degrees(np.arccos(np.clip(float(nm @ nt), -1.0, 1.0))))
    patch = float("nan")
    if points is not None and np.asarray(points).size:
        c = np.asarray(points, dtype=float).reshape(-1, 3).mean(axis=0)
        c = c - (float(nm @ c) + d_meas) * nm  # onto the measured plane
        patch = float(nt @ c + d_true)
    return PlaneError(distance_m=float(d_meas - d_true), normal_deg=angle, patch_m=patch)
