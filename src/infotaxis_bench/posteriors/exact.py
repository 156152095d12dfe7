"""The Gaussian reference posterior (`gaussian`): conjugate Gaussian update of the
exact-physics reference model under a Gaussian prior matched to the source prior's first two
moments. It is not the exact posterior of the scenario's prior (that is `smc`, the exact
surrogate's default; docs/smc.md); it is kept for its closed-form predictive and its speed.
The name `exact`, which it carried until 2026-12-18, still runs it with a warning.

Two-level draws as every posterior returns them (`posteriors/base.py`): a hypothesis `h_s` is
drawn by its evidence weight, then the source coefficients from that hypothesis' Gaussian;
`source[s] = mu0 + Phi a_s` and `field[s, t] = A_h^{-1} M source[s]` (the exact forward solve,
computed through the cached mode solves). The forward model is exact, so the `T` field draws
of one source draw are identical copies, and BALD's second term is the noise entropy alone.
`exact` carries the closed-form predictive at the nodes (`models.exact.NodalPredictive`), so
BALD (paper eq. 1; Houlsby et al. 2011) can be evaluated without sampling error.
"""

from __future__ import annotations

import warnings

import numpy as np

from ..errors import UserInputError
from ..models.exact import ExactPhysicsModel
from ..sensing import Observations
from .base import POSTERIORS, Posterior, PosteriorSamples, check_request


@POSTERIORS.register("gaussian")
class GaussianPosterior(Posterior):
    """`sample(model, obs, S, T, rng)` for an `ExactPhysicsModel` (surrogate name 'exact')."""

    name = "gaussian"

    def check(self, surrogate) -> None:
        if not isinstance(surrogate, ExactPhysicsModel):
            name = getattr(surrogate, "name", type(surrogate).__name__)
            raise UserInputError(
                f"posterior {self.name!r} needs the exact-physics reference surrogate ('exact'), "
                f"got {name!r}; use posterior 'mc_dropout' or 'variational' for learned surrogates"
            )

    def sample(
        self,
        surrogate,
        obs: Observations,
        n_source: int,
        n_field: int,
        rng: np.random.Generator,
    ) -> PosteriorSamples:
        """`PosteriorSamples(source (S, n), field (S, T, n), sigma, predictive=NodalPredictive)`.

        `info` holds `hypothesis (S,)` (the drawn flow index per source draw) and `weights (H,)`.
        """
        self.check(surrogate)
        check_request(surrogate, obs, n_source, n_field)
        post = surrogate.posterior(obs)
        h, a = post.sample_coefficients(int(n_source), rng)
        source = surrogate.source(a)
        field = surrogate.field(a, h)
        field = np.broadcast_to(field[:, None, :], (len(h), int(n_field), field.shape[-1]))
        return PosteriorSamples(
            source=source,
            field=np.array(field),
            sigma=float(obs.sigma),
            predictive=post.predictive(),
            info={"hypothesis": h, "weights": post.weights, "posterior": post},
        )


@POSTERIORS.register("exact")
class ExactPhysicsPosterior(GaussianPosterior):
    """The former name of `gaussian`, kept so that study files and stored studies that name
    it run what they ran; it warns, as `exact`'s default posterior is now `smc`."""

    name = "exact"

    def __init__(self, config=None, **options) -> None:
        warnings.warn(
            "posterior 'exact' is the Gaussian reference, renamed 'gaussian' on 2026-12-18; "
            "name 'gaussian' to keep it, or leave the posterior out for the exact surrogate's "
            "default, 'smc' (the exact posterior, docs/smc.md)",
            FutureWarning,
            stacklevel=3,
        )
        super().__init__(config, **options)
