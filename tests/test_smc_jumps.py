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

import numpy as np
import pytest
from _jumps import prior_mc_share, stationary_share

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
    ref = prior_mc_share(eng, T, d, sigma, theta, counts, 400_000, np.random.default_rng(0))
    assert 0.3 < ref < 0.5  # measured 0.399: both counts carry mass

    s = post.sample(exact, Observations(x, d, sigma), 400, 1, np.random.default_rng(0))
    shares, totals = stationary_share(eng, s.info["posterior"].pops, T, d, sigma)
    assert all(t == 600 for t in totals)  # particles move, none are lost
    # four chain seeds gave 0.388-0.407; without the proposal term 0.257-0.267
    assert abs(np.mean(shares) - ref) < 0.06, (np.mean(shares), ref)
