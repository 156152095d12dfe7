"""Posteriors: ways of drawing `PosteriorSamples` from a surrogate conditioned on observations.

`smc` (the exact posterior of the scenario's prior and physics, the exact surrogate's default)
and `gaussian` (the conjugate Gaussian reference; formerly `exact`, a name that still runs it
with a warning) are numpy and registered on import. The learned posteriors `mc_dropout`,
`refined` and `variational` are listed at once but their modules (and torch, pyro) are
imported only when one is looked up (`Registry.register_lazy`): the exact path never imports
torch.
"""

from __future__ import annotations

from . import smc  # noqa: F401  (registers 'smc')
from .base import POSTERIORS, Posterior, PosteriorSamples
from .exact import ExactPhysicsPosterior, GaussianPosterior

for _name in ("mc_dropout", "refined", "variational"):
    if _name not in POSTERIORS:  # (a module already imported has registered it)
        POSTERIORS.register_lazy(_name, f"{__name__}.{_name}")
del _name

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
