"""MC-dropout posterior (the paper's): dropout kept active at prediction time, two levels.

Masks of the encoder, node decoder and source head give the source draws f_s (S of them);
masks of the basis and flux heads (CNWF) or of the field head (transformer) give the field
draws u_st (T per source). Batched: the S contexts are drawn in one batch of S, and the field
heads run once on S*T copies, each with its own masks (Gal & Ghahramani 2016).
"""

from __future__ import annotations

import numpy as np
import torch

from ..errors import UserInputError
from ..sensing import Observations
from .base import POSTERIORS, Posterior, PosteriorSamples, replace_unconverged


def _check(surrogate, n_source: int, n_field: int) -> None:
    if not hasattr(surrogate, "context"):
        raise UserInputError(
            f"posterior needs a learned surrogate (cnwf, transformer); got {getattr(surrogate, 'name', surrogate)!r}"
        )
    if n_source < 1 or n_field < 1:
        raise UserInputError(f"need n_source >= 1 and n_field >= 1, got {n_source}, {n_field}")


@POSTERIORS.register("mc_dropout")
class MCDropoutPosterior(Posterior):
    name = "mc_dropout"

    def sample(
        self, surrogate, obs: Observations, n_source: int, n_field: int, rng: np.random.Generator
    ) -> PosteriorSamples:
        _check(surrogate, n_source, n_field)
        gen_seed = int(rng.integers(0, 2**62))
        was = surrogate.training
        surrogate.train()  # dropout on (there is no batch norm in these models)
        try:
            with torch.no_grad(), torch.random.fork_rng(devices=[]):
                torch.manual_seed(gen_seed)
                x, d, m = surrogate.tensors([obs])
                ctx = surrogate.context(
                    x.expand(n_source, -1, -1), d.expand(n_source, -1), m.expand(n_source, -1)
                )
                f = surrogate.source(ctx)
                u, conv = surrogate.field_from_context(
                    ctx.repeat(n_field), f.repeat_interleave(n_field, 0)
                )
        finally:
            surrogate.train(was)
        n = f.shape[1]
        flags = conv.numpy().reshape(n_source, n_field)
        src, fld, replaced = replace_unconverged(
            f.double().numpy(), u.double().numpy().reshape(n_source, n_field, n), flags
        )
        return PosteriorSamples(
            src, fld, obs.sigma, info={"converged": flags, "replaced_draws": replaced}
        )
