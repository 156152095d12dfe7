"""Posteriors: ways of drawing `PosteriorSamples` from a surrogate conditioned on observations.

`exact` (conjugate update of the exact-physics reference) is always available; the learned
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
from .exact import ExactPhysicsPosterior


def get_posterior(name: str, **cfg) -> Posterior:
    """Instantiate a registered posterior by name (unknown names list the known ones)."""
    return POSTERIORS.get(name)(**cfg)


def available_posteriors() -> list[str]:
    return POSTERIORS.names()


__all__ = [
    "POSTERIORS",
    "ExactPhysicsPosterior",
    "Posterior",
    "PosteriorSamples",
    "available_posteriors",
    "get_posterior",
]
