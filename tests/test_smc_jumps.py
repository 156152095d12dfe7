"""The birth/death kernel of the `smc` sampler (`jumps=True`) keeps the exact posterior of the
source count when its proposal is far from the prior.

`test_smc::test_jumps_between_counts_keep_the_exact_posterior_of_the_count` checks the count's
share on weak readings, where the births' kernel density is close to the uniform prior and the
Hastings ratio's proposal term `p(c) / q(c)` hardly matters. Here the readings are informative
enough that the particles concentrate (the births' density is many times the prior's where the
posterior is) and the count is still uncertain (p(n = 1 | D) about 0.4), so a ratio without
that term moves the stationary share by about a third: measured 0.26 against the reference 0.40,
while the correct kernel gives 0.39-0.41 over four chain seeds."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy.special import logsumexp

from infotaxis_bench.models import load_surrogate
from infotaxis_bench.posteriors import get_posterior
from infotaxis_bench.scenarios import get_scenario
from infotaxis_bench.sensing import Observations


@pytest.fixture(scope="module")
def smooth():
    return get_scenario("circle", h=0.2, width=0.3)


@pytest.fixture(scope="module")
def exact(smooth):
    return load_surrogate("exact", smooth, n_angles=4)


def _prior_mc_share(eng, T, d, sigma, theta, counts, draws, rng):
    """p(n = counts[0] | D) from the evidences `Z_n = E_prior[L]` by plain prior Monte Carlo,
    the flow known, on the engine's own response tables."""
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


@pytest.mark.slow
def test_birth_death_ratio_keeps_the_count_share_where_births_are_informed(smooth, exact):
    """Counts 1 and 2, known flow, 6 readings at 3 sigma on a two-source instance: the
    stationary share of n = 1 under the jump kernel and the fixed-count sweeps at phi = 1,
    every particle started at n = 2, against prior Monte Carlo (400,000 draws per count; its
    effective sample sizes are about 8,700 and 17,000 here). Fails with the proposal term
    `p(c) / q(c)` left out of the birth and death ratios (share 0.26)."""
    theta, counts = 0.7, (1, 2)
    rng = np.random.default_rng(5)
    inst = smooth.sample(rng, n_sources=2)
    u = smooth.solve(inst.f, smooth.flow(theta))
    dom = smooth.domain
    x = rng.uniform(dom.points.min(0), dom.points.max(0), (56, 2))
    x = x[dom.contains(x)][:6]
    sigma = 3 * smooth.sigma
    d = dom.interpolate(u, x) + sigma * rng.standard_normal(len(x))
    post = get_posterior("smc", n_particles=300, counts=counts, flow=theta, jumps=True)
    eng = post.engine(smooth)
    T = eng.responses.table(x)
    ref = _prior_mc_share(eng, T, d, sigma, theta, counts, 400_000, np.random.default_rng(0))
    assert 0.3 < ref < 0.5  # measured 0.399: both counts carry mass

    s = post.sample(exact, Observations(x, d, sigma), 400, 1, np.random.default_rng(0))
    pops = [copy.deepcopy(p) for p in s.info["posterior"].pops]
    two, one = pops[1], pops[0]
    for name in ("flow", "centres", "amp", "Z", "R"):
        src = getattr(two, name)
        setattr(two, name, np.concatenate([src, src[: 600 - len(src)]]))
        setattr(one, name, getattr(one, name)[:0])
    ll_o = [np.zeros(0), eng._split_ll(two.amp, two.Z, two.R, d, len(d), sigma)[0]]
    ll_n = [np.zeros(0), np.zeros(600)]
    gen = np.random.default_rng(1)
    shares = []
    for it in range(120):
        eng._jump(pops, T, d, len(d), sigma, 1.0, ll_o, ll_n, gen)
        for q, pop in enumerate(pops):
            if len(pop.flow):
                ll_o[q], ll_n[q] = eng._move_compiled(
                    pop, T, d, len(d), sigma, 1.0, ll_o[q], ll_n[q], gen
                )
        assert sum(len(p.flow) for p in pops) == 600  # particles move, none are lost
        if it >= 40:
            shares.append(len(one.flow) / 600)
    # four chain seeds gave 0.388-0.407; without the proposal term 0.257-0.267
    assert abs(np.mean(shares) - ref) < 0.06, (np.mean(shares), ref)
