"""Statistics for method comparisons (scipy): Mann-Whitney U, Hedges' g, paired Wilcoxon and
bootstrap confidence intervals, as the paper reports them."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import stats

FloatArray = NDArray[np.float64]


def hedges_g(a: FloatArray, b: FloatArray) -> float:
    """Hedges' g of (mean(a) - mean(b)) / pooled SD with the small-sample correction.

    With a = Generic errors and b = SHS errors, positive g means greater Generic error (the
    paper's sign). NaN when either group has < 2 samples or the pooled SD is 0.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    na, nb = a.size, b.size
    if na < 2 or nb < 2:
        return float("nan")
    sp = np.sqrt(((na - 1) * a.var(ddof=1) + (nb - 1) * b.var(ddof=1)) / (na + nb - 2))
    if sp == 0:
        return float("nan")
    j = 1.0 - 3.0 / (4.0 * (na + nb) - 9.0)
    return float(j * (a.mean() - b.mean()) / sp)


def mann_whitney(a: FloatArray, b: FloatArray) -> float:
    """Two-sided, unadjusted Mann-Whitney U p-value (NaN for empty groups)."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    if a.size == 0 or b.size == 0:
        return float("nan")
    return float(stats.mannwhitneyu(a, b, alternative="two-sided").pvalue)


def paired_wilcoxon(a: FloatArray, b: FloatArray) -> float:
    """Two-sided paired Wilcoxon signed-rank p-value (NaN if < 2 pairs or all equal)."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    if d.size < 2 or np.all(d == 0):
        return float("nan")
    return float(stats.wilcoxon(d).pvalue)


@dataclass(frozen=True)
class Interval:
    """A point estimate with a confidence interval."""

    estimate: float
    low: float
    high: float


def bootstrap_ci(
    a: FloatArray,
    b: FloatArray | None = None,
    *,
    paired: bool = False,
    level: float = 0.95,
    n_resamples: int = 5000,
    seed: int = 0,
) -> Interval:
    """Bootstrap percentile CI of mean(a) (b None), of mean(a - b) (paired), or of
    mean(a) - mean(b) (independent groups)."""
    rng = np.random.default_rng(seed)
    a = np.asarray(a, dtype=float)
    if b is None or paired:
        x = a if b is None else a - np.asarray(b, dtype=float)
        if x.size == 0:
            return Interval(float("nan"), float("nan"), float("nan"))
        idx = rng.integers(0, x.size, (n_resamples, x.size))
        boot = x[idx].mean(axis=1)
        est = float(x.mean())
    else:
        b = np.asarray(b, dtype=float)
        if a.size == 0 or b.size == 0:
            return Interval(float("nan"), float("nan"), float("nan"))
        boot = a[rng.integers(0, a.size, (n_resamples, a.size))].mean(axis=1) - b[
            rng.integers(0, b.size, (n_resamples, b.size))
        ].mean(axis=1)
        est = float(a.mean() - b.mean())
    alpha = (1.0 - level) / 2.0
    return Interval(est, float(np.quantile(boot, alpha)), float(np.quantile(boot, 1.0 - alpha)))
