"""BALD: Bayesian active learning by disagreement (Houlsby et al. 2011; the paper's eq. 1).

    U(x) = H[u | x, D] - E_{f ~ p(f | D)} H[u | x, f]

from two-level posterior draws `field (S, T, n)` (`T` forward-model draws per source draw)
and Gaussian sensor noise `sigma`: a reading at node `i` is predicted by the mixture
`(1/ST) sum_{s,t} N(u_st(i), sigma^2)` (first term), and given source draw `s` by
`(1/T) sum_t N(u_st(i), sigma^2)` (second term, averaged over `s`). Estimators:

* `accurate`: each mixture entropy by 1-D quadrature on a uniform grid per node (per node and
  source draw for the second term) of spacing `grid_step` sigma spanning the draws +- `tail`
  sigma; every component is evaluated only on its own window of grid points and scattered with
  one `bincount`, all nodes at once, so the cost is `O(n S T tail / grid_step)` whatever the
  spread of the draws. Quadrature error against a 20x finer grid, measured on mixtures of
  Gaussian, spread-out and two-cluster draws: <= 5e-5 nats at the default `grid_step` 1.0,
  5e-6 at 0.75, 1e-7 at 0.5 (Monte Carlo error from S = 16 draws is orders larger). The
  estimate is then exact for the empirical mixtures.
* `fast`: moment-matched Gaussians, `0.5 log(var_total + sigma^2) - mean_s 0.5 log(var_s +
  sigma^2)` (variances over all draws and over `t` within `s`); exact when every mixture is
  Gaussian, a lower-cost surrogate otherwise. Cost: `O(n S T)`.
* `exact`: the closed-form predictive in `samples.predictive` (`Predictive`: a Gaussian mixture
  over flow hypotheses with their own variances), quadrature of its entropy on a grid fine
  enough for the narrowest component, minus the noise entropy `0.5 log(2 pi e sigma^2)`.
* `auto` (default): `exact` when the samples carry a closed-form predictive, else `accurate`.

The first term is the entropy of the average of the second term's mixtures, so `U >= 0` by
concavity of the entropy; negative values within the quadrature error are clipped to 0, and
`U = 0` exactly where all draws agree (set explicitly, not left to round-off).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import xlogy

from ..errors import UserInputError
from ..posteriors.base import PosteriorSamples
from .base import Acquisition, check_positive, register_acquisition

ESTIMATORS = ("auto", "accurate", "fast", "exact")
_BUDGET = 1 << 22  # doubles per chunk of the (rows, components, grid) array (32 MB)
_LOG_2PI_E = float(np.log(2 * np.pi * np.e))


@dataclass(frozen=True)
class BALDConfig:
    """`estimator` in `ESTIMATORS`; `grid_step` quadrature spacing in units of the narrowest
    component's standard deviation; `tail` how far (in those units) the grid extends beyond
    the extreme components."""

    estimator: str = "auto"
    grid_step: float = 1.0
    tail: float = 6.0

    def __post_init__(self) -> None:
        if self.estimator not in ESTIMATORS:
            raise UserInputError(
                f"unknown BALD estimator {self.estimator!r}; known: {', '.join(ESTIMATORS)}"
            )
        check_positive("grid_step", self.grid_step)
        if self.grid_step > 1.5:
            raise UserInputError(
                f"grid_step {self.grid_step} is too coarse for the quadrature; use <= 1.5 "
                "(the default 1.0 is within 5e-5 nats of the converged value)"
            )
        check_positive("tail", self.tail)


def _grid_groups(G: np.ndarray, per_row: int) -> list[tuple[np.ndarray, int]]:
    """Split rows into chunks `(rows, grid size)`: rows grouped by the power-of-two grid size
    they need, each chunk holding at most `_BUDGET / (per_row * size)` rows."""
    size = np.maximum(32, 2 ** np.ceil(np.log2(np.maximum(G, 2)))).astype(np.int64)
    out = []
    for g in np.unique(size):
        rows = np.flatnonzero(size == g)
        step = max(1, _BUDGET // (per_row * int(g)))
        out += [(rows[i : i + step], int(g)) for i in range(0, len(rows), step)]
    return out


def _entropy(p: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """Differential entropy of densities `p (..., G)` sampled with spacing `dx (...)`."""
    return -dx * xlogy(p, p).sum(-1)


def equal_width_entropy(
    centres: np.ndarray, sigma: float, grid_step: float = 1.0, tail: float = 6.0
) -> np.ndarray:
    """Entropy `(R,)` of the equal-weight mixtures `(1/C) sum_c N(centres[r, c], sigma^2)`,
    `centres (R, C)`, by quadrature on a per-row grid of spacing `grid_step * sigma` spanning the
    centres +- `tail * sigma`.

    Each component is evaluated only on the `2 tail / grid_step + 2` grid points of its window
    (the rest is below exp(-tail^2 / 2)) and scattered into the row's grid with one `bincount`
    over a ragged layout, so the cost is `O(R C tail / grid_step)` whatever the spread.
    """
    R, C = centres.shape
    dx = grid_step * sigma
    W = int(np.ceil(2 * tail / grid_step)) + 2
    k = np.arange(W)
    ck = np.exp(-0.5 * (grid_step * k) ** 2)
    out = np.empty(R)
    norm = 1.0 / (np.sqrt(2 * np.pi) * sigma * C)
    step = max(1, _BUDGET // (C * W))
    for r0 in range(0, R, step):
        c = centres[r0 : r0 + step]
        lo = c.min(axis=1) - tail * sigma
        # W spare slots per row so every window fits without masking (they only get tails)
        G = np.ceil((c.max(axis=1) + tail * sigma - lo) / dx).astype(np.int64) + W
        offsets = np.concatenate([[0], np.cumsum(G)])
        j0 = np.floor((c - lo[:, None]) / dx - tail / grid_step).astype(np.int64)
        j0 = np.maximum(j0, 0)
        # exp(-(z0 + a k)^2 / 2) = exp(-z0^2 / 2) * q^k * exp(-a^2 k^2 / 2), q = exp(-a z0):
        # two exponentials per component and a running product instead of W exponentials
        z0 = (lo[:, None] - c) / sigma + j0 * grid_step  # in [-tail - a, -tail]
        vals = np.empty(c.shape + (W,))
        vals[..., 0] = np.exp(-0.5 * z0 * z0)
        vals[..., 1:] = np.exp(-grid_step * z0)[..., None]
        np.cumprod(vals, axis=-1, out=vals)
        vals *= ck
        idx = ((offsets[:-1, None] + j0)[..., None] + k).ravel()  # (c * C * W,)
        if offsets[-1] <= 8 * idx.size:  # dense ragged grid (the usual case)
            p = np.bincount(idx, weights=vals.ravel(), minlength=offsets[-1]) * norm
            out[r0 : r0 + step] = -dx * np.add.reduceat(xlogy(p, p), offsets[:-1])
        else:  # spread >> sigma: only the occupied grid points, so memory stays O(c C W)
            occupied, inv = np.unique(idx, return_inverse=True)
            p = np.bincount(inv, weights=vals.ravel()) * norm
            row = np.searchsorted(offsets, occupied, side="right") - 1
            out[r0 : r0 + step] = -dx * np.bincount(row, weights=xlogy(p, p), minlength=len(c))
    return out


def two_level_entropies(
    field: np.ndarray, sigma: float, grid_step: float = 1.0, tail: float = 6.0
) -> tuple[np.ndarray, np.ndarray]:
    """`H_total (n,)` of the mixture over all `(s, t)` and `mean_s H_s (n,)` of the mixtures over
    `t`, for draws `field (S, T, n)` each widened by `N(0, sigma^2)`."""
    S, T, n = field.shape
    F = np.moveaxis(field, -1, 0)  # (n, S, T)
    H_tot = equal_width_entropy(F.reshape(n, S * T), sigma, grid_step, tail)
    H_in = equal_width_entropy(F.reshape(n * S, T), sigma, grid_step, tail).reshape(n, S)
    return H_tot, H_in.mean(axis=1)


def mixture_entropy(
    weights: np.ndarray,
    mean: np.ndarray,
    var: np.ndarray,
    grid_step: float = 1.0,
    tail: float = 6.0,
) -> np.ndarray:
    """Entropy `(n,)` of the per-node Gaussian mixtures `sum_h w_h N(mean_h, var_h)`,
    `weights (H,)`, `mean, var (H, n)` (var > 0), by quadrature."""
    w = np.asarray(weights, dtype=float)
    sd = np.sqrt(var)  # (H, n)
    lo = np.min(mean - tail * sd, axis=0)
    hi = np.max(mean + tail * sd, axis=0)
    G = np.ceil((hi - lo) / (grid_step * sd.min(axis=0))).astype(np.int64) + 1
    out = np.zeros(mean.shape[1])
    for rows, g in _grid_groups(G, len(w)):
        dx = (hi[rows] - lo[rows]) / (g - 1)
        m, s = mean[:, rows].T[..., None], sd[:, rows].T[..., None]  # (c, H, 1)
        slab = max(1, _BUDGET // (len(rows) * len(w)))  # bounded memory for huge grids
        for g0 in range(0, g, slab):
            t = np.arange(g0, min(g, g0 + slab)) / (g - 1)
            grid = lo[rows, None] + (hi[rows] - lo[rows])[:, None] * t  # (c, slab)
            z = (grid[:, None, :] - m) / s
            p = np.einsum("h,chg->cg", w, np.exp(-0.5 * z * z) / (np.sqrt(2 * np.pi) * s))
            out[rows] += _entropy(p, dx)
    return out


@register_acquisition("bald")
class BALD(Acquisition):
    """Mutual information between a reading at each node and the source (paper eq. 1)."""

    needs_forward_model = True
    Config = BALDConfig

    def utility(self, samples: PosteriorSamples, rng: np.random.Generator) -> np.ndarray:
        cfg, sigma, field = self.config, float(samples.sigma), samples.field
        est = cfg.estimator
        if est == "auto":
            est = "exact" if samples.predictive is not None else "accurate"
        if est == "exact":
            ex = samples.predictive
            if ex is None:
                raise UserInputError(
                    "BALD estimator 'exact' needs a closed-form predictive (posterior 'gaussian'); "
                    "these samples carry none — use estimator 'accurate' or 'fast'"
                )
            H = mixture_entropy(ex.weights, ex.mean, ex.var + sigma**2, cfg.grid_step, cfg.tail)
            U = H - 0.5 * (_LOG_2PI_E + 2 * np.log(sigma))
            agree = np.ptp(ex.mean, axis=0) + ex.var.max(axis=0) == 0
        else:
            flat = field.reshape(-1, field.shape[-1])
            agree = np.ptp(flat, axis=0) == 0
            if est == "fast":
                v_tot = flat.var(axis=0)
                v_in = field.var(axis=1)  # (S, n)
                U = 0.5 * np.log(v_tot + sigma**2) - 0.5 * np.log(v_in + sigma**2).mean(axis=0)
            else:
                H_tot, H_in = two_level_entropies(field, sigma, cfg.grid_step, cfg.tail)
                U = H_tot - H_in
        U = np.clip(U, 0.0, None)
        U[agree] = 0.0
        return U
