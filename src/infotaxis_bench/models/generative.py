"""The scenarios' true generative model as a Pyro program (the prior `exact@smc` infers under).

    flow  ~ U[0, 2 pi)  (circle, site FLOW_SITE: the angle)
            | U{0..62}  (hallway: the index of the open-outlet set in `flow_hypotheses()`)
    n     ~ U{min_sources..max_sources}                            site COUNT_SITE (n - 1)
    c_k   ~ U(A), A = {c in Omega : dist(c, dOmega) >= w}          site CENTRE_SITE (n, 2)
    a_k   ~ U[a_lo, a_hi]                                          site AMPLITUDE_SITE (n,)
    f     = sum_k a_k g(c_k) / sum_j a_j Z(c_j)                    site SOURCE_SITE (n_nodes,)
    u     = A_h^{-1} M f        (the exact FEM solve)              site FIELD_SITE
    d_i   ~ N(u(x_i), sigma^2)                                     site OBS_SITE (k,)

exactly as `Scenario.sample` draws an instance (`scenarios/sources.py`; the amplitudes are
uniform, so the simplex weights `beta_k = a_k Z(c_k) / sum_j a_j Z(c_j)` have the law they
induce, not a Dirichlet). `prior_particles` runs the same program vectorised over a plate of
particles with the count fixed and no solve. Randomness comes from a numpy generator (torch's
RNG is forked and seeded from it), so draws are reproducible per seed in any process.

This program is the specification of the prior. The SMC sampler samples and scores it through
`models.prior.ScenarioPrior`, the same law in numpy (the same draws for the same generator),
so `exact@smc` imports neither torch nor pyro; `tests/test_lean_prior.py` holds the two
together.

A scenario may narrow this prior: `min_sources` (default 1) and `admissible_region` (an
`AdmissibleRegion`, default the one-width rule above; a user's floor plan sets its own margin
and leak region there) are read from it when present.
"""

from __future__ import annotations

import numpy as np
import pyro
import pyro.distributions as dist
import torch
from torch.distributions import constraints

from ..scenarios.sources import gaussian_sources
from .prior import AdmissibleRegion, ScenarioPrior  # noqa: F401  (defined without torch)

FLOW_SITE = "flow"
COUNT_SITE = "n_minus_1"
CENTRE_SITE = "centre"
AMPLITUDE_SITE = "amplitude"
SOURCE_SITE = "source"
FIELD_SITE = "field"
OBS_SITE = "d"


class AdmissibleUniform(dist.TorchDistribution):
    """Uniform distribution on an `AdmissibleRegion` (event shape (2,)); samples from a numpy
    generator seeded from torch's RNG, so `pyro.set_rng_seed` makes it reproducible."""

    arg_constraints: dict = {}
    support = constraints.real_vector

    def __init__(self, region: AdmissibleRegion, batch_shape=(), validate_args=None):
        self.region = region
        super().__init__(torch.Size(batch_shape), torch.Size([2]), validate_args=validate_args)

    def expand(self, batch_shape, _instance=None):
        return AdmissibleUniform(self.region, batch_shape)

    def sample(self, sample_shape=()):
        shape = tuple(sample_shape) + tuple(self.batch_shape)
        seed = int(torch.randint(0, 2**62, ()).item())
        c = self.region.sample(shape or (1,), np.random.default_rng(seed))
        return torch.as_tensor(c.reshape(*shape, 2), dtype=torch.float64)

    def log_prob(self, value):
        v = value.detach().cpu().numpy()
        ok = self.region.contains(v.reshape(-1, 2)).reshape(v.shape[:-1])
        lp = np.where(ok, -np.log(self.region.area), -np.inf)
        return torch.as_tensor(lp, dtype=torch.float64)


class GenerativeModel:
    """The generative model of one scenario (see the module docstring)."""

    def __init__(self, scenario) -> None:
        # the same region, count range and flow family as the numpy prior (one place checks)
        prior = ScenarioPrior(scenario)
        self.scenario = scenario
        self.region, self.min_sources = prior.region, prior.min_sources
        self.continuous, self.n_flows = prior.continuous, prior.n_flows

    def flow_distribution(self) -> dist.Distribution:
        if self.continuous:
            return dist.Uniform(torch.tensor(0.0, dtype=torch.float64), 2 * np.pi)
        return dist.Categorical(logits=torch.zeros(self.n_flows, dtype=torch.float64))

    def amplitude_distribution(self) -> dist.Distribution:
        lo, hi = self.scenario.amplitude_range
        return dist.Uniform(torch.tensor(float(lo), dtype=torch.float64), float(hi))

    def flow_of(self, value: float):
        """The scenario `Flow` of a flow-site value."""
        if self.continuous:
            return self.scenario.flow(float(value))
        return self.scenario.flow_hypotheses()[int(value)]

    def model(self, x: np.ndarray | None = None, d: np.ndarray | None = None):
        """One instance: flow, count, centres, amplitudes, source, FEM field, readings at
        `x (k, 2)` (observed when `d (k,)` is given)."""
        sc = self.scenario
        flow = pyro.sample(FLOW_SITE, self.flow_distribution())
        K, lo = sc.max_sources, self.min_sources
        logits = torch.where(torch.arange(K) >= lo - 1, 0.0, -torch.inf)
        n = int(pyro.sample(COUNT_SITE, dist.Categorical(logits=logits))) + 1
        with pyro.plate("sources", n):
            c = pyro.sample(CENTRE_SITE, AdmissibleUniform(self.region))
            a = pyro.sample(AMPLITUDE_SITE, self.amplitude_distribution())
        f = gaussian_sources(sc.domain, c.numpy(), a.numpy(), sc.width)
        pyro.deterministic(SOURCE_SITE, torch.as_tensor(f))
        u = sc.solve(f, self.flow_of(flow))
        pyro.deterministic(FIELD_SITE, torch.as_tensor(u))
        if x is not None:
            mean = torch.as_tensor(sc.domain.interpolate(u, np.asarray(x, dtype=float)))
            obs = None if d is None else torch.as_tensor(np.asarray(d, dtype=float))
            with pyro.plate("readings", len(mean)):
                pyro.sample(OBS_SITE, dist.Normal(mean, sc.sigma), obs=obs)
        return f, u

    def prior_particles(self, n: int, N: int):
        """Pyro program for `N` prior particles with `n` sources, no solve: sites
        FLOW_SITE `(N,)`, CENTRE_SITE `(N, n, 2)`, AMPLITUDE_SITE `(N, n)`."""
        with pyro.plate("particles", N, dim=-2):
            flow = pyro.sample(FLOW_SITE, self.flow_distribution())
            with pyro.plate("sources", n, dim=-1):
                c = pyro.sample(CENTRE_SITE, AdmissibleUniform(self.region))
                a = pyro.sample(AMPLITUDE_SITE, self.amplitude_distribution())
        return flow, c, a

    def draw(self, program, *args, rng: np.random.Generator):
        """Run `program(*args)` with torch's RNG forked and seeded from `rng`; returns the
        trace's sample values as numpy arrays."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(rng.integers(0, 2**62)))
            tr = pyro.poutine.trace(program).get_trace(*args)
        return {
            name: site["value"].detach().numpy()
            for name, site in tr.nodes.items()
            if site["type"] == "sample" and not site.get("is_observed", False)
        }

    def sample_prior(self, n: int, N: int, rng: np.random.Generator):
        """`flow (N,)`, `centres (N, n, 2)`, `amplitudes (N, n)` from `prior_particles`."""
        v = self.draw(self.prior_particles, n, N, rng=rng)
        flow = np.asarray(v[FLOW_SITE], dtype=float).reshape(N)
        return flow, v[CENTRE_SITE].reshape(N, n, 2), v[AMPLITUDE_SITE].reshape(N, n)

    def in_support(self, centres: np.ndarray, amplitudes: np.ndarray) -> np.ndarray:
        """Bool `(N,)`: every centre admissible and every amplitude in range."""
        lo, hi = self.scenario.amplitude_range
        N = len(amplitudes)
        ok = self.region.contains(centres.reshape(-1, 2)).reshape(N, -1).all(1)
        return ok & np.all((amplitudes >= lo) & (amplitudes <= hi), axis=1)
