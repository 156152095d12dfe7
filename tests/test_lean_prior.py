"""The numpy prior (`models.prior.ScenarioPrior`) against its specification, the Pyro program
`models.generative.GenerativeModel.prior_particles`: the same draws for the same generator,
and the same log-density at the same values."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import TINY_H

from infotaxis_bench.models.generative import (
    AMPLITUDE_SITE,
    CENTRE_SITE,
    FLOW_SITE,
    GenerativeModel,
)
from infotaxis_bench.models.prior import ScenarioPrior, TorchStream
from infotaxis_bench.scenarios import get_scenario

SEEDS = (0, 1, 7, 2026)


@pytest.fixture(scope="module", params=["circle", "hallway"])
def pair(request):
    sc = get_scenario(request.param, h=TINY_H[request.param])
    return GenerativeModel(sc), ScenarioPrior(sc)


def test_the_stream_replays_torch_generator():
    for seed in (0, 5, 2**40 + 3, 2**62 - 1):
        torch.manual_seed(seed)
        u = torch.rand(1000, dtype=torch.float64).numpy()
        r = int(torch.randint(0, 2**62, ()).item())
        q = torch.empty(40, 63, dtype=torch.float64).exponential_(1).numpy()
        s = TorchStream(seed)
        assert np.array_equal(s.rand((1000,)), u)
        assert s.seed62() == r
        assert np.array_equal(s.uniform_index((40,), 63), q.argmin(-1))


@pytest.mark.parametrize("n", [1, 3, 5])
def test_the_same_draws_as_the_pyro_program(pair, n):
    gm, prior = pair
    for seed in SEEDS:
        r1, r2 = np.random.default_rng(seed), np.random.default_rng(seed)
        ref = gm.sample_prior(n, 64, r1)
        got = prior.sample_prior(n, 64, r2)
        for a, b in zip(ref, got, strict=True):
            assert a.shape == b.shape and a.dtype == b.dtype
            assert np.array_equal(a, b)
        assert r1.integers(2**62) == r2.integers(2**62)  # the generator left in one state


def _pyro_log_prob(gm, n, flow, centres, amplitudes) -> np.ndarray:
    """Per-particle log-density of `prior_particles` conditioned on the given values."""
    import pyro

    N = len(flow)
    data = {
        FLOW_SITE: torch.as_tensor(
            flow.reshape(N, 1), dtype=torch.float64 if gm.continuous else torch.long
        ),
        CENTRE_SITE: torch.as_tensor(centres),
        AMPLITUDE_SITE: torch.as_tensor(amplitudes),
    }
    tr = pyro.poutine.trace(pyro.poutine.condition(gm.prior_particles, data=data)).get_trace(n, N)
    tr.compute_log_prob()
    lp = tr.nodes[FLOW_SITE]["log_prob"].reshape(N).double()
    for site in (CENTRE_SITE, AMPLITUDE_SITE):
        lp = lp + tr.nodes[site]["log_prob"].reshape(N, n).sum(-1)
    return lp.numpy()


@pytest.mark.parametrize("n", [1, 4])
def test_the_same_log_density_on_the_same_draws(pair, n):
    gm, prior = pair
    flow, c, a = prior.sample_prior(n, 32, np.random.default_rng(3))
    ref = _pyro_log_prob(gm, n, flow, c, a)
    got = prior.log_prob(flow, c, a)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    # off the support: a centre outside A, an amplitude out of range, a flow outside its set
    bad_c, bad_a, bad_f = c.copy(), a.copy(), flow.copy()
    bad_c[0, 0] = prior.region.lo - 1.0
    bad_a[1, -1] = prior.scenario.amplitude_range[1] + 0.1
    bad_f[2] = -0.5
    lp = prior.log_prob(bad_f, bad_c, bad_a)
    assert np.all(np.isneginf(lp[:3])) and np.array_equal(lp[3:], got[3:])


def test_the_support_is_the_programs(pair):
    gm, prior = pair
    _, c, a = prior.sample_prior(2, 16, np.random.default_rng(4))
    a[0, 0] = 9.0
    c[1, 1] = prior.region.hi + 1.0
    assert np.array_equal(gm.in_support(c, a), prior.in_support(c, a))
    assert prior.min_sources == gm.min_sources and prior.n_flows == gm.n_flows
