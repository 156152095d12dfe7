"""Compiled MCMC sweeps of the `smc` sampler (numba): the per-source centre moves and the
joint amplitude move of one sweep in one call, and the flow proposals, with the proposals,
the Hastings terms, the raster test, the gathers, the likelihoods and the Metropolis test
fused per particle.

They draw their random numbers from the caller's `numpy.random.Generator` inside the
compiled code (numba shares the generator's state and its algorithms), in the order in which
the numpy reference (`SMCEngine._move`, `smc_proposals`) draws them: every uniform of a
proposal's mixture choice, then every random-walk step, then the kernel-density picks and
steps, then the prior draws on A (candidate batches as `AdmissibleRegion.sample` draws
them), then the acceptance uniforms. The two paths therefore consume the same stream and make
the same decisions up to the rounding of the likelihoods (`tests/test_smc_kernels.py`). One
call replaces the dozens of array passes per move that cost the numpy-driven sweep about as
much as its gathers (`reports/benchmarks.md`).

Shapes as in `models/kernels.py`: `N` particles, `n` sources, `m` readings (`m0`
assimilated), `F x L` table rows, `Q` kernel-density points.
"""

from __future__ import annotations

import numpy as np

from .kernels import (
    _TWO_PI,
    _beta,
    _jit,
    _order,
    _split_ll,
    _workspace,
    moved_source,
)
from .proposal_kernels import log_sum_exp_into, raster_contains, raster_point


@_jit
def _lse3(a, b, c):
    mx = max(a, max(b, c))
    return mx + np.log(np.exp(a - mx) + np.exp(b - mx) + np.exp(c - mx))


@_jit
def _region_draws(rng, total, R, lo, hi, step, width, out):
    """`AdmissibleRegion.sample((total,))` into `out (>= total, 2)`: batches of
    `2 total + 16` uniform candidates in the bounding box, kept where admissible, until
    `total` are kept (the same draws and the same points). False if 1000 batches keep too
    few."""
    got = 0
    cand = np.empty((2 * total + 16, 2))
    for _ in range(1000):
        for i in range(cand.shape[0]):
            cand[i, 0] = lo[0] + (hi[0] - lo[0]) * rng.random()
            cand[i, 1] = lo[1] + (hi[1] - lo[1]) * rng.random()
        keep = raster_contains(cand, R, lo, hi, step, width)
        for i in range(cand.shape[0]):
            if keep[i] and got < total:
                out[got, 0], out[got, 1] = cand[i, 0], cand[i, 1]
                got += 1
        if got >= total:
            return True
    return False


@_jit
def _log_kde1(x, y, pts, g, norm, buf):
    """The log kernel density at (x, y) of the kernels at `pts (Q, 2)` (`g = -1 / (2 h^2)`);
    `buf (2, Q)` work space (exponents, exponentials)."""
    e, v = buf[0], buf[1]
    for q in range(pts.shape[0]):
        dx = x - pts[q, 0]
        dy = y - pts[q, 1]
        e[q] = (dx * dx + dy * dy) * g
    return log_sum_exp_into(e, v, norm)


@_jit
def centre_amp_sweep(
    rng, table, L, mass_table, flows, centres, amp, Z, R, kde_c, pts, h, step, step_a,
    mix, log_u, amp_lo, amp_hi, raster, rlo, rhi, rstep, width, d, m0, sigma, phi, ll_o, ll_n,
    origin, gstep, nx, ny, n_flows, continuous, acc, wacc,
):  # fmt: skip
    """One sweep's centre moves (each source in turn) and its joint amplitude move, in place
    on the population (`centres`, `Z`, `R`, `amp`, the centres' kernel densities `kde_c`,
    the log-likelihoods `ll_o`, `ll_n`). Centre proposals: the mixture of
    `smc_proposals._CentreProposal` (`mix = (p_walk, p_kde)`; random walk of scale `step`,
    the kernel density of bandwidth `h` on `pts (Q, 2)`, the uniform law on A whose log
    density is `log_u`). The acceptance rate of each move goes to `acc (n + 1,)`, its random
    walk's own rate to `wacc` (NaN where no walk was proposed). Returns False if a prior draw
    on A found too few admissible points (the caller raises)."""
    N, n = amp.shape
    m = d.shape[0]
    p_walk, p_kde = mix[0], mix[1]
    lw_walk, lw_kde = np.log(p_walk), np.log(p_kde)
    lw_prior = np.log(1.0 - p_walk - p_kde) + log_u
    Q = pts.shape[0]
    g = -0.5 / (h * h)
    knorm = np.log(Q * _TWO_PI * h * h)
    wnorm = np.log(_TWO_PI * step * step)
    u = np.empty(N)
    new = np.empty((N, 2))
    pick = np.empty(N, np.int64)
    kde_new, log_q = np.empty(N), np.empty(N)
    ok = np.zeros(N, np.bool_)
    r_new = np.empty((N, m))
    z_new = np.empty(N)
    lo, ln = np.zeros(N), np.zeros(N)
    prior = np.empty((N, 2))
    kbuf = np.empty((2, Q))
    ws = _workspace(n, m, sigma)
    beta, pred, inv, const = ws[4:]
    for k in range(n):
        # the proposals, drawn as `_CentreProposal.propose` draws them
        for p in range(N):
            u[p] = rng.random()
        for p in range(N):
            new[p, 0] = centres[p, k, 0] + step * rng.standard_normal()
            new[p, 1] = centres[p, k, 1] + step * rng.standard_normal()
        n_prior = 0
        for p in range(N):
            if u[p] >= p_walk and u[p] < p_walk + p_kde:
                pick[p] = rng.integers(0, Q)
            elif u[p] >= p_walk + p_kde:
                n_prior += 1
        for p in range(N):
            if u[p] >= p_walk and u[p] < p_walk + p_kde:
                new[p, 0] = pts[pick[p], 0] + h * rng.standard_normal()
                new[p, 1] = pts[pick[p], 1] + h * rng.standard_normal()
        if n_prior:
            if not _region_draws(rng, n_prior, raster, rlo, rhi, rstep, width, prior):
                return False
            j = 0
            for p in range(N):
                if u[p] >= p_walk + p_kde:
                    new[p, 0], new[p, 1] = prior[j, 0], prior[j, 1]
                    j += 1
        # Hastings terms and the raster test
        for p in range(N):
            dx = new[p, 0] - centres[p, k, 0]
            dy = new[p, 1] - centres[p, k, 1]
            walk = -0.5 * (dx * dx + dy * dy) / (step * step) - wnorm
            kde_new[p] = _log_kde1(new[p, 0], new[p, 1], pts, g, knorm, kbuf)
            log_q[p] = _lse3(lw_walk + walk, lw_kde + kde_c[p, k], lw_prior) - _lse3(
                lw_walk + walk, lw_kde + kde_new[p], lw_prior
            )
            ok[p] = raster_point(new[p, 0], new[p, 1], raster, rlo, rhi, rstep, width)
        # the moved source's responses, mass and likelihoods (table order, for the cache)
        for p in _order(flows, new, origin, gstep, ny, n_flows, continuous):
            if ok[p]:
                z_new[p], lo[p], ln[p] = moved_source(
                    table, L, mass_table, flows, new, p, k, amp, Z, R, d, m0,
                    origin, gstep, nx, ny, n_flows, continuous, ws, r_new[p],
                )  # fmt: skip
        # Metropolis-Hastings, the uniforms drawn for every particle
        n_acc, n_walk, n_walk_acc = 0, 0, 0
        for p in range(N):
            v = rng.random()
            prop = lo[p] + phi * ln[p] + log_q[p] if ok[p] else -np.inf
            a = np.log(v) < prop - (ll_o[p] + phi * ll_n[p])
            is_walk = u[p] < p_walk
            n_walk += is_walk
            if a:
                n_acc += 1
                n_walk_acc += is_walk
                centres[p, k, 0], centres[p, k, 1] = new[p, 0], new[p, 1]
                for c in range(m):
                    R[p, k, c] = r_new[p, c]
                Z[p, k] = z_new[p]
                kde_c[p, k] = kde_new[p]
                ll_o[p], ll_n[p] = lo[p], ln[p]
        acc[k] = n_acc / N
        wacc[k] = n_walk_acc / n_walk if n_walk else np.nan
    # the amplitudes, jointly: a Gaussian random walk within the prior's box
    a_new = np.empty((N, n))
    for p in range(N):
        for j in range(n):
            a_new[p, j] = amp[p, j] + step_a * rng.standard_normal()
    for p in range(N):
        good = True
        for j in range(n):
            good &= raster_point(centres[p, j, 0], centres[p, j, 1], raster, rlo, rhi, rstep, width)
            good &= a_new[p, j] >= amp_lo and a_new[p, j] <= amp_hi
        ok[p] = good
        _beta(a_new, Z, p, beta)
        lo[p], ln[p] = _split_ll(beta, R[p], -1, pred, d, m0, inv, const, pred)
    n_acc = 0
    for p in range(N):
        v = rng.random()
        prop = lo[p] + phi * ln[p] if ok[p] else -np.inf
        if np.log(v) < prop - (ll_o[p] + phi * ll_n[p]):
            n_acc += 1
            for j in range(n):
                amp[p, j] = a_new[p, j]
            ll_o[p], ll_n[p] = lo[p], ln[p]
    acc[n] = n_acc / N
    wacc[n] = acc[n]
    return True


@_jit
def _wrap(x):
    return (x + np.pi) % _TWO_PI - np.pi


@_jit
def _log_kde_wrapped1(to, pts, h, norm, buf, pts_in_range):
    """The log wrapped kernel density at angle `to` of the kernels at `pts (Q,)`, bandwidth
    `h`; `buf (2, Q)` work space (exponents, exponentials); `pts_in_range`: every point is in
    [0, 2 pi]."""
    e, v = buf[0], buf[1]
    if pts_in_range and to >= 0.0 and to <= _TWO_PI:
        # x = to - pts + pi is in [-pi, 3 pi]: its reduction mod 2 pi is the one addition or
        # subtraction of 2 pi of the general loop below (adding or subtracting 0.0 is
        # exact), without its branches, so this loop vectorises and gives the same numbers
        for q in range(pts.shape[0]):
            x = to - pts[q] + np.pi
            x = x + (_TWO_PI if x < 0.0 else 0.0) - (_TWO_PI if x >= _TWO_PI else 0.0)
            x = (x - np.pi) / h
            e[q] = -0.5 * x * x
    else:
        for q in range(pts.shape[0]):
            x = to - pts[q] + np.pi
            # np.mod(x, 2 pi), exactly, without the division where one addition or
            # subtraction of 2 pi gives it (that is exact for x in [-2 pi, 4 pi))
            if x < 0.0 and x >= -_TWO_PI:
                x += _TWO_PI
            elif x >= _TWO_PI and x < 2.0 * _TWO_PI:
                x -= _TWO_PI
            elif not (x >= 0.0 and x < _TWO_PI):
                x = x % _TWO_PI
            x = (x - np.pi) / h
            e[q] = -0.5 * x * x
    return log_sum_exp_into(e, v, norm)


@_jit
def angle_propose(rng, flow, pts, h, kde_flow, mix, out, log_q, kde_new, walk):
    """`_FlowProposal.propose` for a continuous angle, drawn as it draws: the proposals
    `out (N,)`, their Hastings terms `log_q`, their kernel densities `kde_new` and the random
    walk's mask `walk`, given the kernel densities `kde_flow` at the current angles."""
    N, Q = flow.shape[0], pts.shape[0]
    p_walk, p_kde = mix[0], mix[1]
    lw_walk, lw_kde = np.log(p_walk), np.log(p_kde)
    lw_prior = np.log(1.0 - p_walk - p_kde) - np.log(_TWO_PI)
    norm = np.log(Q * np.sqrt(_TWO_PI) * h)
    wnorm = np.log(np.sqrt(_TWO_PI) * h)
    u = np.empty(N)
    for p in range(N):
        u[p] = rng.random()
    for p in range(N):
        out[p] = flow[p] + h * rng.standard_normal()
    pick = np.empty(N, np.int64)
    kbuf = np.empty((2, Q))
    pts_in_range = True
    for q in range(Q):
        pts_in_range &= pts[q] >= 0.0 and pts[q] <= _TWO_PI
    for p in range(N):
        if u[p] >= p_walk and u[p] < p_walk + p_kde:
            pick[p] = rng.integers(0, Q)
    for p in range(N):
        if u[p] >= p_walk and u[p] < p_walk + p_kde:
            out[p] = pts[pick[p]] + h * rng.standard_normal()
    for p in range(N):
        if u[p] >= p_walk + p_kde:
            out[p] = rng.uniform(0.0, _TWO_PI)
    for p in range(N):
        out[p] = out[p] % _TWO_PI
        dd = _wrap(out[p] - flow[p]) / h
        wk = -0.5 * dd * dd - wnorm
        kde_new[p] = _log_kde_wrapped1(out[p], pts, h, norm, kbuf, pts_in_range)
        log_q[p] = _lse3(lw_walk + wk, lw_kde + kde_flow[p], lw_prior) - _lse3(
            lw_walk + wk, lw_kde + kde_new[p], lw_prior
        )
        walk[p] = u[p] < p_walk
