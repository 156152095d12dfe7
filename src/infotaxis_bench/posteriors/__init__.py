"""Posteriors: ways of drawing `PosteriorSamples` from a surrogate conditioned on observations.

`smc` (the exact posterior of the scenario's prior and physics, the exact surrogate's default)
and `gaussian` (the conjugate Gaussian reference; formerly `exact`, a name that still runs it
with a warning) are always available; the learned
posteriors `mc_dropout`, `refined` and `variational` register when their modules (and torch/pyro) import.
"""

from __future__ import annotations

from . import (
    mc_dropout,  # noqa: F401  (registers 'mc_dropout')
    refined,  # noqa: F401  (registers 'refined')
    smc,  # noqa: F401  (registers 'smc')
    variational,  # noqa: F401  (registers 'variational')
)
from .base import POSTERIORS, Posterior, PosteriorSamples
from .exact import ExactPhysicsPosterior, GaussianPosterior

# Class decorator, as `register_acquisition` and `register_controller`: registers a Posterior
# subclass under a name and sets its `name` attribute (a taken name is refused).
register_posterior = POSTERIORS.register_named


def get_posterior(name: str, **cfg) -> Posterior:
    """Instantiate a registered posterior by name (unknown names list the known ones)."""
    return POSTERIORS.get(name)(**cfg)


def available_posteriors() -> list[str]:
    return POSTERIORS.names()


__all__ = [
    "POSTERIORS",
    "ExactPhysicsPosterior",
    "GaussianPosterior",
    "Posterior",
    "PosteriorSamples",
    "available_posteriors",
    "get_posterior",
    "register_posterior",
]
