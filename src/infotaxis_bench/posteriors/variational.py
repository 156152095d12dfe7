"""Variational posterior: mean-field Gaussian over the head weights, fitted online with SVI.

The source head and the field heads (CNWF basis/flux heads, or the baseline's field head) get
priors `Normal(trained weight, prior_scale * (|w| + 0.01))` (models/pyro_model.py); an
`AutoNormal` guide (initialised at the prior means) is fitted to the current observations by
`Trace_ELBO` (or, with `elbo="mean_field"`, `TraceMeanField_ELBO`: the Gaussian-to-Gaussian
KL in closed form instead of its one-sample estimate) for `steps` Adam steps, with dropout off.
Draws: source-head weights from guide draw s give f_s; field-head weights from T further guide
draws give u_st = G_t(f_s). Cost: `steps` model evaluations per posterior plus S*T head
evaluations.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyro
import torch
from pyro.infer import SVI, Trace_ELBO, TraceMeanField_ELBO
from pyro.infer.autoguide import AutoNormal, init_to_mean

from ..errors import UserInputError
from ..sensing import Observations
from .base import (
    GLOBAL_STATE_LOCK,
    POSTERIORS,
    Posterior,
    PosteriorSamples,
    check_request,
    replace_unconverged,
)
from .mc_dropout import _check

ELBOS = {"trace": Trace_ELBO, "mean_field": TraceMeanField_ELBO}


MAX_STEPS = 100_000  # SVI steps of one fit (the default is 50)


@dataclass(frozen=True)
class VariationalConfig:
    """`steps` and `lr` of the SVI fit, `prior_scale` of the head-weight priors, `elbo`
    "trace" or "mean_field". lr 3e-4 (50 steps) was chosen on validation instances (seed 1,
    circle CNWF): with 1e-2 the fit overfits the readings through the field heads and the
    source gets worse than the trained point estimate (reports/benchmarks.md, "Posteriors")."""

    steps: int = 50
    lr: float = 3e-4
    prior_scale: float = 0.05
    elbo: str = "trace"

    def __post_init__(self) -> None:
        if self.steps < 0 or self.lr <= 0 or self.prior_scale <= 0:
            raise UserInputError(
                f"need steps >= 0, lr > 0, prior_scale > 0; got {self.steps}, {self.lr}, "
                f"{self.prior_scale}"
            )
        if self.steps > MAX_STEPS:
            raise UserInputError(
                f"variational steps must be at most {MAX_STEPS:,}, got {self.steps:,} (each "
                "is a pass of the fit, per posterior evaluation)"
            )
        if self.elbo not in ELBOS:
            raise UserInputError(
                f"variational elbo must be one of {sorted(ELBOS)}, got {self.elbo!r}"
            )


@POSTERIORS.register("variational")
class VariationalPosterior(Posterior):
    name = "variational"
    ELBOS = ELBOS
    Config = VariationalConfig

    def __init__(self, config=None, **options) -> None:
        super().__init__(config, **options)
        c = self.config
        self.steps, self.lr, self.prior_scale, self.elbo = c.steps, c.lr, c.prior_scale, c.elbo

    def check(self, surrogate) -> None:
        _check(surrogate)

    def sample(
        self, surrogate, obs: Observations, n_source: int, n_field: int, rng: np.random.Generator
    ) -> PosteriorSamples:
        _check(surrogate)
        check_request(surrogate, obs, n_source, n_field)
        seed = int(rng.integers(0, 2**62))
        with GLOBAL_STATE_LOCK:  # Pyro's param store and torch's RNG are process-global
            return self._fit_and_draw(surrogate, obs, n_source, n_field, seed)

    def _fit_and_draw(self, surrogate, obs, n_source: int, n_field: int, seed: int):
        from ..models.pyro_model import FIELD_SITE, SOURCE_SITE, SurrogateModel, bayesian_heads

        bayes, src_names, fld_names = bayesian_heads(surrogate, self.prior_scale)
        bayes.eval()
        domain = surrogate.domain
        if domain is None:
            raise UserInputError(
                "the surrogate serves no domain; build it with build_model or load_surrogate"
            )
        model = SurrogateModel(bayes, domain, obs.sigma)
        pyro.clear_param_store()  # the guide's parameters live in Pyro's store for this call only
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            guide = AutoNormal(model, init_loc_fn=init_to_mean, init_scale=1e-3)
            svi = SVI(model, guide, pyro.optim.Adam({"lr": self.lr}), self.ELBOS[self.elbo]())
            for _ in range(self.steps if len(obs) else 0):
                svi.step(obs)
            guide(obs)  # make sure the guide is initialised even with 0 steps
            with torch.no_grad():
                draws = [guide() for _ in range(n_source * (n_field + 1))]
                S, T = n_source, n_field
                src, fld, conv = [], [], []
                for s in range(S):
                    base = draws[s * (T + 1)]
                    cond = {k: v for k, v in base.items() if k in src_names}
                    tr = pyro.poutine.trace(pyro.poutine.condition(model, data={**base})).get_trace(
                        obs
                    )
                    f = tr.nodes[SOURCE_SITE]["value"]
                    src.append(f)
                    row, crow = [], []
                    for t in range(T):
                        fdraw = draws[s * (T + 1) + 1 + t]
                        data = {**cond, **{k: v for k, v in fdraw.items() if k in fld_names}}
                        tr = pyro.poutine.trace(pyro.poutine.condition(model, data=data)).get_trace(
                            obs
                        )
                        row.append(tr.nodes[FIELD_SITE]["value"])
                        crow.append(bool(tr.nodes["_RETURN"]["value"][2][0]))
                    fld.append(torch.stack(row))
                    conv.append(crow)
        pyro.clear_param_store()
        flags = np.array(conv)
        source, field, replaced = replace_unconverged(
            torch.stack(src).double().numpy(), torch.stack(fld).double().numpy(), flags
        )
        return PosteriorSamples(
            source, field, obs.sigma, info={"converged": flags, "replaced_draws": replaced}
        )
