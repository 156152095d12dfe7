"""Compiled kernels (numba) of the SMC proposals: the Gaussian kernel densities of the centre
and angle proposals, and the admissible region's raster test and rejection sampler.

They take the same inputs and give the same numbers as their numpy references
(`smc_proposals._CentreProposal.log_kde`, `_FlowProposal.log_kde`, `AdmissibleRegion.contains`
and `AdmissibleRegion.sample`, the same candidates drawn from the caller's generator);
`tests/test_smc_kernels.py` compares them. The likelihood's kernels (stencils, gathers, masses,
log-likelihoods) are in `models/kernels.py`, whose on-disk compilation cache these share.
"""

from __future__ import annotations

import numpy as np

from ..errors import UserInputError
from .kernels import _TWO_PI, _jit, exp_into


@_jit
def _kde_exponents(c, pts, g):
    P, Q = c.shape[0], pts.shape[0]
    out = np.empty((P, Q))
    for p in range(P):
        for q in range(Q):
            dx = c[p, 0] - pts[q, 0]
            dy = c[p, 1] - pts[q, 1]
            out[p, q] = (dx * dx + dy * dy) * g
    return out


@_jit
def _wrapped_exponents(to, pts, h):
    P, Q = to.shape[0], pts.shape[0]
    out = np.empty((P, Q))
    for p in range(P):
        for q in range(Q):
            x = ((to[p] - pts[q] + np.pi) % _TWO_PI - np.pi) / h
            out[p, q] = -0.5 * x * x
    return out


@_jit
def log_sum_exp_into(e, v, norm):
    """`log(sum(exp(e))) - norm` of exponents `e (Q,)`, with `v (Q,)` (another array) the
    work space of the exponentials; -inf where they all underflow."""
    exp_into(e, v)
    s = 0.0
    for q in range(e.shape[0]):
        s += v[q]
    return np.log(s) - norm if s > 0.0 else -np.inf


@_jit
def _log_sum_exp0(E, norm):
    """`log(sum(exp(E), 1)) - norm` `(P,)` of exponents `E (P, Q)`, -inf where
    a row's exponentials all underflow."""
    P, Q = E.shape
    out = np.empty(P)
    row = np.empty(Q)
    for p in range(P):
        out[p] = log_sum_exp_into(E[p], row, norm)
    return out


def log_kde(c, pts, h):
    """Log Gaussian kernel density `(P,)` (bandwidth `h`) of `pts (Q, 2)` at `c (P, 2)`;
    -inf where every kernel underflows."""
    E = _kde_exponents(c, pts, -0.5 / (h * h))
    return _log_sum_exp0(E, np.log(len(pts) * _TWO_PI * h * h))


def log_kde_wrapped(to, pts, h):
    """Log wrapped Gaussian kernel density `(P,)` of angles `pts (Q,)` at angles `to (P,)`
    (each kernel wrapped once: the nearest image)."""
    E = _wrapped_exponents(to, pts, float(h))
    return _log_sum_exp0(E, np.log(len(pts) * np.sqrt(_TWO_PI) * h))


def region_sample(region, shape, rng):
    """`AdmissibleRegion.sample` (the same candidates from `rng`, the same acceptance) with
    the compiled raster test."""
    total = int(np.prod(shape))
    out = np.empty((0, 2))
    R, lo, hi, step, width = region._raster, region.lo, region.hi, float(region.step), region.width
    for _ in range(1000):
        cand = lo + (hi - lo) * rng.random((2 * total + 16, 2))
        out = np.vstack([out, cand[raster_contains(cand, R, lo, hi, step, width)]])
        if len(out) >= total:
            return out[:total].reshape(*shape, 2)
    raise UserInputError(f"no admissible source centres (width {region.width} too large)")


@_jit
def raster_point(x, y, R, lo, hi, step, width):
    """`AdmissibleRegion.contains` of one point (bilinear signed distance on a raster >= width)."""
    if not (x >= lo[0] and x <= hi[0] and y >= lo[1] and y <= hi[1]):
        return False
    sx, sy = R.shape[0] - 2, R.shape[1] - 2
    ux = (x - lo[0]) / step
    uy = (y - lo[1]) / step
    i = min(int(np.floor(ux)), sx)
    j = min(int(np.floor(uy)), sy)
    tx, ty = ux - i, uy - j
    v = (
        R[i, j] * (1 - tx) * (1 - ty)
        + R[i + 1, j] * tx * (1 - ty)
        + R[i, j + 1] * (1 - tx) * ty
        + R[i + 1, j + 1] * tx * ty
    ) - width
    return v >= 0


@_jit
def raster_contains(c, R, lo, hi, step, width):
    """`AdmissibleRegion.contains` (bilinear signed distance on a raster >= width)."""
    P = c.shape[0]
    out = np.zeros(P, np.bool_)
    for p in range(P):
        out[p] = raster_point(c[p, 0], c[p, 1], R, lo, hi, step, width)
    return out
