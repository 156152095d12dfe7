"""Variance acquisition: the paper's baseline `U_var(x) = sigma_u(x)` ("Active sensing via
mutual information"), the spread of the predicted field over all posterior draws.

It needs no forward model (only field draws, e.g. a transformer's `u` head) and ignores what
the reading would say about the source. With the exact reference's closed-form predictive it
uses the mixture variance in closed form (like BALD there). Note: for a single flow hypothesis
(linear-Gaussian model) BALD = 0.5 log(1 + s^2 / sigma^2) is a monotone function of the
predictive variance s^2, so the two rank sites identically; they differ only through the
mixture over flows (and, for learned surrogates, through the two-level draws).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import UserInputError
from ..posteriors.base import PosteriorSamples
from .base import Acquisition, register_acquisition

STATISTICS = ("std", "var")


@dataclass(frozen=True)
class VarianceConfig:
    """`statistic`: 'std' (the paper's sigma_u, default) or 'var' (same maximisers)."""

    statistic: str = "std"

    def __post_init__(self) -> None:
        if self.statistic not in STATISTICS:
            raise UserInputError(
                f"unknown variance statistic {self.statistic!r}; known: {', '.join(STATISTICS)}"
            )


@register_acquisition("variance")
class Variance(Acquisition):
    """`sigma_u(x_i)` over all `S * T` field draws (population standard deviation), `(n,)`."""

    needs_forward_model = False
    Config = VarianceConfig

    def utility(self, samples: PosteriorSamples, rng: np.random.Generator) -> np.ndarray:
        pred = samples.predictive
        if pred is not None and hasattr(pred, "weights") and hasattr(pred, "var"):
            # closed-form predictive (exact reference): the mixture's variance, so that BALD
            # (closed form there too) and variance are compared without Monte Carlo noise
            w = np.asarray(pred.weights)[:, None]
            mean = (w * pred.mean).sum(0)
            v = (w * (pred.var + pred.mean**2)).sum(0) - mean**2
            v = np.clip(v, 0.0, None)
        else:
            flat = samples.field.reshape(-1, samples.field.shape[-1])
            v = flat.var(axis=0)
            v[np.ptp(flat, axis=0) == 0] = 0.0
        return np.sqrt(v) if self.config.statistic == "std" else v
