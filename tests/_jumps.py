"""Shared pieces of the birth/death tests (`test_smc.py`, `test_smc_jumps.py`): the count's
posterior by prior Monte Carlo, and the stationary share of the jump kernel alone."""

from __future__ import annotations

import copy

import numpy as np
from scipy.special import logsumexp


def prior_mc_share(eng, T, d, sigma, theta, counts, draws, rng) -> float:
    """p(n = counts[0] | D) from the evidences `Z_n = E_prior[L]` by plain prior Monte Carlo
    (`draws` per count, in batches of 50,000), the flow known, on the engine's own tables."""
    lo, hi = eng.scenario.amplitude_range
    log_z = []
    for n in counts:
        ll = []
        for _ in range(draws // 50_000):
            P = 50_000
            c = np.stack([eng.model.region.sample((P,), rng) for _ in range(n)], 1)
            a = rng.uniform(lo, hi, (P, n))
            Z = eng.responses.mass(c.reshape(-1, 2)).reshape(P, n)
            r = eng.responses.responses(T, np.full(P * n, theta), c.reshape(-1, 2))
            beta = a * Z / (a * Z).sum(1, keepdims=True)
            pred = np.einsum("pn,pnk->pk", beta, r.reshape(P, n, -1))
            ll.append(-0.5 * np.sum(((d - pred) / sigma) ** 2, 1))
        ll = np.concatenate(ll)
        log_z.append(logsumexp(ll) - np.log(len(ll)))
    return float(np.exp(log_z[0] - logsumexp(log_z)))


def stationary_share(eng, pops, T, d, sigma, iters=120, burn=40, seed=1):
    """The jump kernel and the fixed-count sweeps alone at phi = 1, counts (1, 2), every one
    of 600 particles started at n = 2 (copies of `pops[1]`'s): the share of n = 1 after each
    iteration past `burn`, and the particle total after every iteration."""
    pops = [copy.deepcopy(p) for p in pops]
    one, two = pops
    for name in ("flow", "centres", "amp", "Z", "R"):
        src = getattr(two, name)
        setattr(two, name, np.concatenate([src, src[: 600 - len(src)]]))
        setattr(one, name, getattr(one, name)[:0])
    ll_o = [np.zeros(0), eng._split_ll(two.amp, two.Z, two.R, d, len(d), sigma)[0]]
    ll_n = [np.zeros(0), np.zeros(600)]
    gen = np.random.default_rng(seed)
    shares, totals = [], []
    for it in range(iters):
        eng._jump(pops, T, d, len(d), sigma, 1.0, ll_o, ll_n, gen)
        for q, pop in enumerate(pops):
            if len(pop.flow):
                ll_o[q], ll_n[q] = eng._move_compiled(
                    pop, T, d, len(d), sigma, 1.0, ll_o[q], ll_n[q], gen
                )
        totals.append(sum(len(p.flow) for p in pops))
        if it >= burn:
            shares.append(len(one.flow) / 600)
    return np.array(shares), totals
