"""Random acquisition: i.i.d. uniform utilities, so a maximiser is a uniformly random node.

The sanity baseline for the BALD and variance acquisitions (paper, "Active sensing via mutual
information"; Houlsby et al. 2011 compare against it as well). Under a greedy batch rule the
robots' sites are distinct random nodes; under gradient ascent the robots random-walk.
"""

from __future__ import annotations

import numpy as np

from ..posteriors.base import PosteriorSamples
from .base import Acquisition, NoConfig, register_acquisition


@register_acquisition("random")
class Random(Acquisition):
    """`U ~ U[0, 1)` independently per node, `(n,)`; reproducible through `rng`."""

    needs_forward_model = False
    Config = NoConfig

    def utility(self, samples: PosteriorSamples, rng: np.random.Generator) -> np.ndarray:
        return rng.random(samples.field.shape[-1])
