"""The exact posterior: conjugate Gaussian update of the exact-physics reference model.

Two-level draws as every posterior returns them (`posteriors/base.py`): a hypothesis `h_s` is
drawn by its evidence weight, then the source coefficients from that hypothesis' Gaussian;
`source[s] = mu0 + Phi a_s` and `field[s, t] = A_h^{-1} M source[s]` (the exact forward solve,
computed through the cached mode solves). The forward model is exact, so the `T` field draws
of one source draw are identical copies, and BALD's second term is the noise entropy alone.
`exact` carries the closed-form predictive at the nodes (`models.exact.NodalPredictive`), so
BALD (paper eq. 1; Houlsby et al. 2011) can be evaluated without sampling error.
"""

from __future__ import annotations

import numpy as np

from ..errors import UserInputError
from ..models.exact import ExactPhysicsModel
from ..sensing import Observations
from .base import POSTERIORS, Posterior, PosteriorSamples, check_request


@POSTERIORS.register("exact")
class ExactPhysicsPosterior(Posterior):
    """`sample(model, obs, S, T, rng)` for an `ExactPhysicsModel` (surrogate name 'exact')."""

    name = "exact"

    def check(self, surrogate) -> None:
        if not isinstance(surrogate, ExactPhysicsModel):
            name = getattr(surrogate, "name", type(surrogate).__name__)
            raise UserInputError(
                f"posterior 'exact' needs the exact-physics reference surrogate ('exact'), "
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
