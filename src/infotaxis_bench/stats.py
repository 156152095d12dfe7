"""Statistics of results, in one place: Student-t intervals of means and paired bootstrap
intervals of ratios of means.

Intervals are two-sided at `LEVEL`; bootstrap intervals use `scipy.stats.bootstrap` with a
fixed seed, so every table and report is a deterministic function of its input files.
"""

from __future__ import annotations

import numpy as np
from scipy import stats

LEVEL = 0.95
BOOTSTRAP_SEED = 0
BOOTSTRAP_DRAWS = 2000


# ---- statistics ----------------------------------------------------------------------------------
def mean_interval(
    values: np.ndarray, axis: int = -1, level: float = LEVEL, nonnegative: bool = False
):
    """Mean, lower and upper bound of a Student-t interval, and the count, along `axis`.

    NaNs are ignored (padded or failed trials). With fewer than two finite values the bounds
    are NaN (no interval can be stated). `nonnegative=True` (errors, distances, fractions)
    clips the lower bound at 0, where the quantity's range ends.
    """
    v = np.asarray(values, dtype=float)
    n = np.sum(np.isfinite(v), axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.where(np.isfinite(v), v, 0.0).sum(axis=axis)
        mean = np.where(n > 0, s / np.maximum(n, 1), np.nan)
        dev = np.where(np.isfinite(v), v - np.expand_dims(mean, axis), 0.0)
        var = np.where(n > 1, (dev**2).sum(axis=axis) / np.maximum(n - 1, 1), np.nan)
        half = stats.t.ppf(0.5 + level / 2, np.maximum(n - 1, 1)) * np.sqrt(var / np.maximum(n, 1))
    half = np.where(n > 1, half, np.nan)
    lo = mean - half
    if nonnegative:
        lo = np.where(np.isnan(lo), lo, np.maximum(lo, 0.0))
    return mean, lo, mean + half, n


def ratio_interval(
    num: np.ndarray, den: np.ndarray, level: float = LEVEL, seed: int = BOOTSTRAP_SEED
) -> tuple[float, float, float]:
    """Ratio of means `mean(num) / mean(den)` of paired samples, with a percentile bootstrap
    interval (`scipy.stats.bootstrap`, `paired=True`: resampling is over pairs, since the
    same test instances or trials were scored by both sides).

    Pairs with a NaN on either side are dropped.
    """
    num, den = np.asarray(num, float), np.asarray(den, float)
    ok = np.isfinite(num) & np.isfinite(den)
    num, den = num[ok], den[ok]
    if len(num) == 0 or den.mean() == 0:
        return np.nan, np.nan, np.nan
    r = float(num.mean() / den.mean())
    if len(num) < 2:
        return r, np.nan, np.nan

    def ratio(a, b, axis=-1):
        with np.errstate(invalid="ignore", divide="ignore"):
            return a.mean(axis=axis) / b.mean(axis=axis)

    res = stats.bootstrap(
        (num, den),
        ratio,
        paired=True,
        vectorized=True,
        n_resamples=BOOTSTRAP_DRAWS,
        confidence_level=level,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    ci = res.confidence_interval
    return r, float(ci.low), float(ci.high)
