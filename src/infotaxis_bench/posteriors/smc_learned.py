"""`smc` on the CNWF's learned forward map: exact inference over the sources through learned
physics (`cnwf@smc`).

Given readings D the CNWF's coarse operator is fixed by its latent z(D) (dropout off: the
deterministic model). Its linear part maps a source to the readings linearly,

    u(x_i) = H_i W^T L(z)^{-1} W M f = f . y_i,      y_i = M W^T L(z)^{-T} W H_i^T,

with `W (P, n)` the interior coarse functions, `L (P, P)` the interior coarse operator (eta
K_hat + the learned skew advection + the learned diffusion), `M` the fine consistent mass and
`H` the P1 interpolation at the sensors. A source of bumps `f = sum_k beta_k g^(c_k)` then
reads `sum_k beta_k r_i(c_k)` with `r_i(c) = g^(c) . y_i`: the structure `exact@smc` samples,
with one flow (the learned operator of these readings) instead of the scenario's family. The
table costs one P x P solve with k right-hand sides and the lattice product
(`ResponseMap.fill`); the sampler is `exact@smc`'s engine with its flow fixed.

Left out: the CNWF's bounded nonlinear flux (`models/cnwf.py`). How much it moves the readings
is measured, against the noise, by `benchmarks/smc_learned.py` (`reports/benchmarks.md`).

The target is the scenario's own prior over the sources (count, centres, amplitudes) and
Gaussian noise of variance `sigma^2 + tau^2`, `tau` the model discrepancy of the learned map:
`tau="fit"` (the default) fits it per sensor count m as the RMS error of the learned readings of
the true source against the exact readings, over `TAU_INSTANCES` validation instances (seed 1,
never the test seed) with uniform sensor sets, the latent encoded from their noisy readings;
a number gives it. The draws' fields are the learned linear map's (the model the likelihood
uses) and their noise is `sqrt(sigma^2 + tau^2)`.

Every call starts from the prior with all readings: the latent, and so the table, changes with
each new reading, so `exact@smc`'s bridge from the last posterior does not apply (it would need
a bridge between two tables); kept histories are not used.
"""

from __future__ import annotations

import weakref
from dataclasses import replace

import numpy as np
import torch

from ..sensing import Observations
from .base import GLOBAL_STATE_LOCK
from .smc_engine import SMCEngine, SMCState

#: validation instances (seed 1) of the discrepancy fit, per sensor count
TAU_INSTANCES = 32
_TAU: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # model -> {m: tau}


def is_learned_forward(surrogate) -> bool:
    """Whether `surrogate` is a CNWF (a learned coarse forward operator to sample through)."""
    return bool(getattr(surrogate, "has_forward_model", False)) and hasattr(surrogate, "operator")


class LearnedSMCEngine(SMCEngine):
    """`SMCEngine` whose one tabulated flow is the learned operator of the readings."""

    def __init__(self, scenario, cfg) -> None:
        super().__init__(scenario, replace(cfg, flow=0.0))

    def _response_map(self, cls, product: str):
        return cls(self.scenario, self.cfg.spacing, self.cfg.n_angles, product, flows=[None])


class LearnedState(SMCState):
    """An `SMCState` of the learned map: `forward(f)` is the learned field of a source."""

    def __init__(self, engine, pops, m, W, L, mass_apply):
        super().__init__(engine, pops, m, 0)
        self._W, self._L, self._mass = W, L, mass_apply

    def map_flow(self):
        return None  # no flow of the scenario's family: the learned operator (`forward`)

    def forward(self, sources: np.ndarray) -> np.ndarray:
        """Learned linear fields `(S, n)` of sources `(S, n)` (or `(n,)` -> `(n,)`)."""
        f = np.atleast_2d(np.asarray(sources, dtype=float))
        b = self._W @ self._mass(f).T  # (P, S)
        u = (self._W.T @ np.linalg.solve(self._L, b)).T
        return u if np.ndim(sources) == 2 else u[0]


def _operator(model, obs: Observations):
    """`W (P, n)`, `L (P, P)` (float64) of the deterministic model for the readings `obs`."""
    with GLOBAL_STATE_LOCK, torch.no_grad():
        was = model.training
        model.eval()
        try:
            op = model.operator(model.context(*model.tensors([obs])))
        finally:
            model.train(was)
    return op.W[0, : model.P].double().numpy(), op.L[0].double().numpy()


def _mass_apply(model):
    def apply(f):
        t = torch.as_tensor(np.ascontiguousarray(f), dtype=model.mesh.points.dtype)
        return model.mesh.mass_apply(t).double().numpy()

    return apply


def adjoints(model, obs: Observations):
    """The learned readings' adjoint vectors `Y (n, k)` (`u(x_i) = f . Y[:, i]`) and the
    operator `W, L`."""
    W, L = _operator(model, obs)
    H = model.domain.interpolation_matrix(obs.x)  # (k, n); raises for points outside Omega
    lam = np.linalg.solve(L.T, np.asarray((H @ W.T).T))  # (P, k)
    Y = _mass_apply(model)((W.T @ lam).T).T  # (n, k); M is symmetric
    return Y, W, L


def fit_tau(model, scenario, m: int) -> float:
    """The model discrepancy at `m` readings (see the module docstring), cached per model."""
    from ..training.sampler import ObservationSampler
    from ..validation import sensor_set

    per = _TAU.setdefault(model, {})
    if m in per:
        return per[m]
    if m == 0:
        per[m] = 0.0
        return 0.0
    sampler = ObservationSampler(scenario.domain, sigma=scenario.sigma)
    rng = np.random.default_rng([1, m, 7])
    err = []
    for i in range(TAU_INSTANCES):
        inst = scenario.sample(rng)
        obs = sensor_set(sampler, inst.u, m, (1, i, m, 7))
        Y, _, _ = adjoints(model, obs)
        clean = scenario.domain.interpolate(inst.u, obs.x)
        err.append(inst.f @ Y - clean)
    per[m] = float(np.sqrt(np.mean(np.concatenate(err) ** 2)))
    return per[m]


def noise(posterior, model, scenario, m: int) -> float:
    tau = posterior.config.tau
    return fit_tau(model, scenario, m) if tau == "fit" else float(tau)


def update(engine: LearnedSMCEngine, model, obs: Observations, tau: float, rng) -> LearnedState:
    """The posterior over the sources given `obs` through the learned map, from the prior."""
    Y, W, L = adjoints(model, obs)
    table = engine.responses.fill(Y)
    s = float(np.sqrt(obs.sigma**2 + tau**2))
    pops = []
    if engine.cfg.jumps:
        pops = [engine.prior_population(n, rng) for n in engine.counts]
        engine.assimilate_joint(pops, table, obs.d, 0, s, rng)
    else:
        for n in engine.counts:
            pop = engine.prior_population(n, rng)
            engine.assimilate(pop, table, obs.d, 0, s, rng)
            pops.append(pop)
    return LearnedState(engine, pops, len(obs), W, L, _mass_apply(model))
