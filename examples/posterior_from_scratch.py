"""A posterior written from scratch: prior draws resampled by the readings' likelihood.

Run it from the repository root (from another folder it writes `results/` there):

    python examples/posterior_from_scratch.py

It registers the posterior `prior_resampling` and runs BALD on it against BALD on the
Gaussian reference, 3 robots, 2 trials of 2 iterations on a coarse circle mesh; it takes a
few seconds and writes `results/posterior_from_scratch.nc`. A study file uses the posterior
after `load_plugin_file("examples/posterior_from_scratch.py")` (`infotaxis_bench.plugins`),
which also ships it to `processes` and `dask` workers (docs/plugins.md).

The posterior subclasses only the contract, `Posterior`: `sample(surrogate, obs, n_source,
n_field, rng)` returns `PosteriorSamples(source (S, n), field (S, T, n), sigma)`. It draws
`n_prior` sources and flows from the exact surrogate's prior (coefficients `a ~ N(0, I)`, a
flow hypothesis uniformly), weighs each by the Gaussian likelihood of the readings, and
resamples `S = n_source` of them. The exact forward model is deterministic, so the `T =
n_field` field draws of a source draw are copies. Crude (few distinct draws once readings
are many), but short enough to read in one sitting.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.posteriors import Posterior, PosteriorSamples, register_posterior
from infotaxis_bench.studies import Arm, Study


@dataclass(frozen=True)
class PriorResamplingConfig:
    n_prior: int = 2000  # prior draws weighed per update

    def __post_init__(self) -> None:
        if not (isinstance(self.n_prior, int) and self.n_prior >= 1):
            raise UserInputError(f"n_prior must be a positive integer, got {self.n_prior!r}")


@register_posterior("prior_resampling")
class PriorResampling(Posterior):
    """Prior draws of the exact surrogate, resampled in proportion to the readings' likelihood."""

    Config = PriorResamplingConfig

    def check(self, surrogate) -> None:
        if not hasattr(surrogate, "field_modes"):
            raise UserInputError(
                f"posterior 'prior_resampling' needs the exact surrogate, got {surrogate.name!r}"
            )

    def sample(self, surrogate, obs, n_source, n_field, rng) -> PosteriorSamples:
        self.check(surrogate)
        n_prior, n_flows = self.config.n_prior, len(surrogate.hypotheses)
        a = rng.standard_normal((n_prior, surrogate.n_modes))  # (M, r) source coefficients
        h = rng.integers(n_flows, size=n_prior)  # (M,) flow hypotheses
        fields = surrogate.field(a, h)  # (M, n) exact fields
        if len(obs):
            misfit = surrogate.domain.interpolate(fields, obs.x) - obs.d  # (M, k)
            log_w = -0.5 * np.sum(misfit**2, axis=1) / obs.sigma**2
        else:
            log_w = np.zeros(n_prior)
        w = np.exp(log_w - log_w.max())
        pick = rng.choice(n_prior, size=n_source, p=w / w.sum())  # (S,)
        field = np.repeat(fields[pick][:, None, :], n_field, axis=1)  # (S, T, n)
        return PosteriorSamples(
            source=surrogate.source(a[pick]), field=field, sigma=float(obs.sigma)
        )


bald = Arm("bald-gaussian", surrogate="exact", posterior="gaussian", acquisition="bald")
mine = Arm(
    "bald-resampling",
    surrogate="exact",
    posterior="prior_resampling",
    posterior_config={"n_prior": 2000},
    acquisition="bald",
)
study = Study(
    name="posterior_from_scratch",
    arms=[bald, mine],
    scenario="circle",
    scenario_kwargs={"h": 0.2},  # a coarse mesh: seconds per trial
    n_robots=3,
    n_iterations=2,
    n_trials=2,
    n_source=8,
    n_field=2,
    seed=1,
)

if __name__ == "__main__":  # worker processes re-import this file
    ds = study.run(executor="serial", out="results/posterior_from_scratch.nc", overwrite=True)
    print(ds.swap_dims(arm="label")["w2"].mean("trial").to_pandas().round(3))
