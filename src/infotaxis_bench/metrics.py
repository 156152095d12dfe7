"""Source-reconstruction metrics.

Exact Wasserstein-2 between two source densities on the same mesh, via POT's network-simplex
`emd2` with the squared Euclidean cost between node coordinates. Node weights are lumped
mass x density, normalised to probability vectors. `w2_squared` returns W2^2 (the unit of
the paper's Table I is ambiguous; every table here states which it shows). A study may pass
another ground cost as `cost`: the squared geodesic distances inside the domain
(`Study(metric_config={"ground": "geodesic"})`, `geometry.geodesic.Geodesic.node_distances`).

POT is imported on first use (`_pot`). When installed, torch is one of POT's backends, which
this module never uses (numpy arrays only); if torch is not imported yet, POT is imported with
its torch backend off (`POT_BACKEND_DISABLE_PYTORCH`, for that import only), so scoring an
`exact` run never loads torch. A process that wants POT's torch backend imports torch first.
"""

from __future__ import annotations

import os
import sys

import numpy as np

MAX_ITER = 10_000_000  # network-simplex iterations; POT returns a suboptimal cost past it


def _pot():
    """The `ot` module (see the module docstring for its torch backend)."""
    if "ot" in sys.modules or "torch" in sys.modules:
        import ot

        return ot
    key, was = "POT_BACKEND_DISABLE_PYTORCH", os.environ.get("POT_BACKEND_DISABLE_PYTORCH")
    os.environ[key] = "1"
    try:
        import ot
    finally:
        if was is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = was
    return ot


def node_measure(f: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Probability vector over nodes from a nodal density (negative parts clipped)."""
    a = np.clip(np.asarray(f, dtype=float), 0.0, None) * weights
    s = a.sum()
    if not np.isfinite(s) or s <= 0:
        raise ValueError("source estimate has no positive mass; cannot compute W2")
    return a / s


def cost_matrix(points: np.ndarray) -> np.ndarray:
    return _pot().dist(points, points, metric="sqeuclidean")


def w2_squared(
    f_pred: np.ndarray,
    f_true: np.ndarray,
    points: np.ndarray,
    weights: np.ndarray,
    cost: np.ndarray | None = None,
    support_tol: float = 0.0,
) -> float:
    """Exact W2^2 between two nodal densities `(n,)` on nodes `points (n, 2)`.

    `support_tol` > 0 drops nodes whose probability is below `support_tol` times the largest
    one (renormalising) to shrink the transport problem; 0 keeps the problem exact.
    """
    a = node_measure(f_pred, weights)
    b = node_measure(f_true, weights)
    ia = np.flatnonzero(a > support_tol * a.max()) if support_tol > 0 else np.arange(len(a))
    ib = np.flatnonzero(b > support_tol * b.max()) if support_tol > 0 else np.arange(len(b))
    a, b = a[ia] / a[ia].sum(), b[ib] / b[ib].sum()
    if cost is not None:
        M = cost[np.ix_(ia, ib)]
    else:
        M = _pot().dist(points[ia], points[ib], metric="sqeuclidean")
    cost, log = _pot().emd2(a, b, M, numItermax=MAX_ITER, log=True)
    if log.get("warning"):
        from .errors import SolverError

        raise SolverError(f"exact W2 (network simplex) did not finish: {log['warning']}")
    return float(cost)


def w2(f_pred, f_true, points, weights, cost=None) -> float:
    return float(np.sqrt(max(w2_squared(f_pred, f_true, points, weights, cost), 0.0)))


def mixture_log_density(pred: np.ndarray, d: np.ndarray, sigma: float) -> np.ndarray:
    """Log density `(..., K)` of readings `d (..., K)` under the equal-weight mixture of the
    draws `pred (..., R, K)`: `log (1/R) sum_r N(d; pred_r, sigma^2)` (the sampled predictive)."""
    from scipy.special import logsumexp

    logp = -0.5 * ((d[..., None, :] - pred) / sigma) ** 2 - 0.5 * np.log(2 * np.pi * sigma**2)
    return logsumexp(logp, axis=-2) - np.log(pred.shape[-2])


#: which estimator `predictive_coverage` is (stored with evaluation results: runs with another
#: estimator are not joined)
COVERAGE_ESTIMATOR = "mixture-pit"


def predictive_coverage(pred: np.ndarray, d: np.ndarray, sigma: float, level: float = 0.9):
    """Fraction of readings `d (..., K)` inside the central `level` interval of the predictive
    mixture `(1/R) sum_r N(pred_r, sigma^2)` of the draws `pred (..., R, K)`: the mixture's CDF
    at the reading (its probability integral transform) lies in `[(1 - level)/2, (1 + level)/2]`.

    The interval is the mixture's own, not the sample quantiles of R noisy draws: those cover a
    new draw of the same law only about `(R - 1) level / (R + 1)` of the time (0.845 for R = 32
    at level 0.9), so a calibrated posterior read as over-confident. The mixture's interval is
    exact where the noise dominates the draws' spread; where the spread dominates it tends to
    the share of the R + 1 ranks of a new draw inside it (0.88 for R = 32), so with few draws a
    calibrated posterior scores slightly under `level` (`tests/test_metrics.py` checks 0.88 to
    0.91 for R = 32).
    """
    from scipy.special import ndtr

    cdf = ndtr((np.asarray(d)[..., None, :] - pred) / sigma).mean(-2)
    lo, hi = (1 - level) / 2, (1 + level) / 2
    return float(np.mean((cdf >= lo) & (cdf <= hi)))


def w2_barycenter(
    sources: np.ndarray,
    points: np.ndarray,
    weights: np.ndarray,
    rng: np.random.Generator,
    k: int = 100,
    support_tol: float = 1e-3,
    max_iter: int = 10,
) -> tuple[np.ndarray, np.ndarray]:
    """Free-support W2 barycenter of the nodal densities `sources (S, n)`: `k` points `(k, 2)`
    with equal weights `(k,)` (POT `ot.lp.free_support_barycenter`, exact transport per
    iteration; started from `k` points drawn from the draws' average measure). It minimises
    the average W2^2 to the draws, so for posterior draws it is the Bayes estimate under W2^2
    loss (the draws' empirical posterior)."""
    locs, ws = [], []
    for f in np.atleast_2d(sources):
        a = node_measure(f, weights)
        keep = np.flatnonzero(a > support_tol * a.max())
        locs.append(points[keep])
        ws.append(a[keep] / a[keep].sum())
    pool = np.concatenate(locs)
    pw = np.concatenate(ws) / len(ws)
    X0 = pool[rng.choice(len(pool), size=k, p=pw / pw.sum())]
    X0 = X0 + 1e-9 * rng.standard_normal(X0.shape)  # distinct support points
    X = _pot().lp.free_support_barycenter(locs, ws, X0, numItermax=max_iter)
    return X, np.full(k, 1.0 / k)


def w2_barycenter_to(
    sources: np.ndarray,
    f_true: np.ndarray,
    points: np.ndarray,
    weights: np.ndarray,
    rng: np.random.Generator,
    support_tol: float = 1e-6,
) -> float:
    """W2^2 (exact) from the (default-size) W2 barycenter of `sources (S, n)` to the nodal density `f_true`."""
    X, b = w2_barycenter(sources, points, weights, rng)
    a = node_measure(f_true, weights)
    keep = np.flatnonzero(a > support_tol * a.max())
    M = _pot().dist(X, points[keep], metric="sqeuclidean")
    return float(_pot().emd2(b, a[keep] / a[keep].sum(), M, numItermax=MAX_ITER))
