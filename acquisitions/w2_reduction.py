"""Expected reduction of the W2 error: a decision-focused acquisition.

The bench scores the posterior-mean source estimate by its W2^2 to the true source
(`infotaxis_bench.metrics.w2_squared`, exact transport on the mesh). This rule sends a robot
where one more reading is expected to lower that error most, rather than where it is most
informative about the source as a whole (BALD): a reading that tells apart two draws a
hair's breadth apart is worth little to the W2 error, one that tells apart two distant modes
is worth their distance. With source draws `f_1..f_S` (equal weights a priori), their masses
`m_s` and weights `w` (sum 1) the estimate is the mean `f_w = sum_s w_s f_s`, and

    R(w)  = sum_r w_r W2^2(f_w, f_r)        the expected W2^2 of the estimate under the draws
    U(x)  = R(1/S) - E_{y ~ p(y | x, D)} R(w(x, y)),
    w_r(x, y) proportional to (1/T) sum_t N(y; u_rt(x), sigma^2)

(U is in the metric's unit: squared length). Approximations, stated:

1. *Transport.* `W2^2(f_w, f_r)` is replaced by its upper bound `sum_s v_s W2^2(f_s, f_r)`,
   `v_s = w_s m_s / sum_q w_q m_q` (the estimate's mixture weights once normalised), from the
   joint convexity of W2^2 (glue the pairwise optimal couplings). It is exact when `f_r` is a
   point mass and tight for narrow single-bump draws; it overstates the error when the
   mixture of differently placed draws looks like a multi-source draw. Then `R(w) = w^T D v`
   with `D` the draws' pairwise W2^2, exact by network simplex: `S (S - 1) / 2` solves per call.
2. *Draws.* `n_draws` source draws (an evenly spaced subset of the S, with all their field
   draws) stand for the posterior; the estimate after a reading is their importance-reweighted
   mean, not a re-run posterior.
3. *Hypothetical readings.* Stratified over the predictive's components: for each kept source
   draw s, `n_readings` readings `y = u_st(x) + sigma eps` (t cycling through its field draws),
   with the same `eps` at every node (common random numbers, so sites are compared on the same
   noise). The expectation is the mean over these `n_draws x n_readings` readings.

`U = 0` exactly where all draws predict the same reading. It can dip slightly below 0 by
Monte Carlo error: the posterior mean is not the W2 Bayes estimate (the barycenter is), so a
reading need not lower the error of the mean in expectation either. Cost per call: the
transport solves plus `O(n n_draws^2 n_readings T)`.

A plug-in file, not part of the package: a study loads it by path,
`infotaxis_bench.plugins.load_plugin_file("acquisitions/w2_reduction.py")`, and the runner
ships its text to every worker (docs/plugins.md). It needs the mesh (node coordinates and
lumped weights), which the study binds (`Acquisition.bind`). Compared with BALD in
[reports/acquisitions.md](../reports/acquisitions.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp, softmax

from infotaxis_bench.acquisitions import Acquisition, register_acquisition
from infotaxis_bench.errors import UserInputError
from infotaxis_bench.metrics import cost_matrix, node_measure, w2_squared
from infotaxis_bench.posteriors import PosteriorSamples

_BUDGET = 1 << 22  # doubles per chunk of the (S, S * M, nodes, T) likelihood array
_MAX_CACHED_COST_NODES = 6000  # above this an n x n cost matrix is not kept


@dataclass(frozen=True)
class W2ReductionConfig:
    """`n_draws` source draws kept (at most), `n_readings` hypothetical readings per kept draw
    and site, `support_tol` the transport problems' support cut (nodes below this fraction of
    a draw's largest mass are dropped, `metrics.w2_squared`: at 1e-3 the W2^2 between circle
    instances moved by about 0.1 % against the uncut problem, at a sixth of its cost)."""

    n_draws: int = 8
    n_readings: int = 4
    support_tol: float = 1e-3

    def __post_init__(self) -> None:
        for what in ("n_draws", "n_readings"):
            v = getattr(self, what)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
                raise UserInputError(f"{what} must be a positive integer, got {v!r}")
        if self.n_draws < 2:
            raise UserInputError("n_draws must be at least 2 (a spread needs two draws), got 1")
        if not (0 <= self.support_tol < 1):
            raise UserInputError(f"support_tol must be in [0, 1), got {self.support_tol!r}")


def kept_draws(S: int, n_draws: int) -> np.ndarray:
    """Indices of the source draws the rule uses: all, or `n_draws` evenly spaced ones."""
    if S <= n_draws:
        return np.arange(S)
    return np.unique(np.linspace(0, S - 1, n_draws).round().astype(int))


def pairwise_w2_squared(source, points, weights, cost=None, support_tol=0.0) -> np.ndarray:
    """`D (S, S)`: exact W2^2 between the source draws `(S, n)` (symmetric, zero diagonal)."""
    S = len(source)
    for s in range(S):
        try:
            node_measure(source[s], weights)
        except ValueError:
            raise UserInputError(
                f"source draw {s} has no positive mass: its W2 distance is undefined"
            ) from None
    D = np.zeros((S, S))
    for s in range(S):
        for r in range(s + 1, S):
            D[s, r] = D[r, s] = w2_squared(
                source[s], source[r], points, weights, cost, support_tol=support_tol
            )
    return D


def expected_risk(field, sigma, D, mass, eps) -> np.ndarray:
    """`(n,)`: the mean over hypothetical readings of `R(w) = w^T D v` after one reading at each
    node (module docstring). `field (S, T, n)`, `D (S, S)`, `mass (S,)`, `eps (S, M)`."""
    S, T, n = field.shape
    M = eps.shape[1]
    t = np.arange(M) % T
    out = np.empty(n)
    step = max(1, _BUDGET // (S * S * M * T))
    for x0 in range(0, n, step):
        F = field[:, :, x0 : x0 + step]  # (S, T, c)
        y = F[:, t] + sigma * eps[:, :, None]  # (S, M, c): stratum s, reading m
        z = (y[None, :, :, :, None] - np.moveaxis(F, 1, -1)[:, None, None]) / sigma
        loglik = logsumexp(-0.5 * z * z, axis=-1)  # (S_r, S, M, c)
        w = softmax(loglik, axis=0)
        v = w * mass[:, None, None, None]
        v /= v.sum(axis=0)
        out[x0 : x0 + step] = np.einsum("rsmc,rq,qsmc->c", w, D, v) / (S * M)
    return out


@register_acquisition("w2_reduction")
class W2Reduction(Acquisition):
    """Expected reduction of the W2^2 error of the posterior-mean source estimate after one
    reading at each node."""

    Config = W2ReductionConfig
    needs_domain = True

    def _cost(self) -> np.ndarray | None:
        d = self.domain
        if d.n > _MAX_CACHED_COST_NODES:
            return None
        cached = getattr(self, "_cost_for", None)
        if cached is None or cached[0] is not d:
            self._cost_for = (d, cost_matrix(d.points))
        return self._cost_for[1]

    def utility(self, samples: PosteriorSamples, rng: np.random.Generator) -> np.ndarray:
        cfg, d = self.config, self.domain
        keep = kept_draws(len(samples.source), cfg.n_draws)
        source, field = samples.source[keep], samples.field[keep]
        D = pairwise_w2_squared(source, d.points, d.weights, self._cost(), cfg.support_tol)
        mass = (np.clip(source, 0.0, None) * d.weights).sum(axis=1)
        eps = rng.standard_normal((len(keep), cfg.n_readings))
        v0 = mass / mass.sum()
        U = float(D.mean(axis=0) @ v0) - expected_risk(field, float(samples.sigma), D, mass, eps)
        flat = samples.field.reshape(-1, samples.field.shape[-1])
        U[np.ptp(flat, axis=0) == 0] = 0.0
        return U
