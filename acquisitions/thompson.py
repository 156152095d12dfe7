"""Thompson sampling: each robot heads for the peak of one posterior draw.

Thompson's rule (Thompson 1933) acts as if one draw from the posterior were the truth; for a
team, one distinct draw per robot (the batch rule of Kandasamy et al. 2018, "Parallelised
Bayesian optimisation via Thompson sampling"). Here the draw's peak is where that hypothesis
predicts the highest reading (`target="field"`, the argmax of a field draw `u_st`) or where it
puts the source (`target="source"`, the argmax of the source draw `f_s`).

A plug-in file, not part of the package: a study loads it by path,
`infotaxis_bench.plugins.load_plugin_file("acquisitions/thompson.py")`, and the runner ships
its text to every worker (docs/plugins.md). Compared with BALD in
[reports/acquisitions.md](../reports/acquisitions.md).

The acquisition returns one team utility on the mesh nodes (the contract: `(n,)`), built so
that the team rule of `global_waypoint` sends the robots to the peaks of distinct draws. The
source draws are taken in a random order `s_1, ..., s_S`, each with one of its field draws
`t_i` at random; with `p_i` the peak of draw i,

    U(p_i) = 1 + (S - i + 1) / S     (the first draw in the order peaking at that node)
    U(x)   = (m(x) - min m) / (2 ptp m)   at every other node, m the mean field draw,

so every peak outranks every other node and earlier draws outrank later ones. Greedy with an
exclusion radius then gives robot after robot the peak of the next draw in the order; a draw
whose peak lies within the radius of a site already taken is passed over for the next one, and
the mean-field term only decides once every peak is excluded. Under a distributed controller
each robot's own posterior gives its own order (robots sharing a history share one, so they
head for the same first peak); the gradient controller mostly climbs the mean-field term (a
peak shows in the recovered gradient only next to it). Cost: `O(S n)`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from infotaxis_bench.acquisitions import Acquisition, register_acquisition
from infotaxis_bench.errors import UserInputError
from infotaxis_bench.posteriors import PosteriorSamples

TARGETS = ("field", "source")


@dataclass(frozen=True)
class ThompsonConfig:
    """`target`: the peak of the draw's field (where it predicts the highest reading) or of its
    source density."""

    target: str = "field"

    def __post_init__(self) -> None:
        if self.target not in TARGETS:
            raise UserInputError(
                f"unknown Thompson target {self.target!r}; known: {', '.join(TARGETS)}"
            )


def draw_order(samples: PosteriorSamples, rng: np.random.Generator):
    """The draws in the order the robots take them: source draw indices `(S,)` (a random
    permutation) and the field draw of each `(S,)` (uniform over `T`)."""
    S, T, _ = samples.field.shape
    return rng.permutation(S), rng.integers(T, size=S)


@register_acquisition("thompson")
class Thompson(Acquisition):
    """Thompson sampling: the team's sites are the peaks of distinct posterior draws, taken in
    a random order."""

    Config = ThompsonConfig

    def peaks(self, samples: PosteriorSamples, rng: np.random.Generator) -> np.ndarray:
        """Node indices `(S,)`: the peak of each draw, in the order the robots take them."""
        order, t = draw_order(samples, rng)
        draws = samples.field[order, t] if self.config.target == "field" else samples.source[order]
        return np.argmax(draws, axis=1)

    def utility(self, samples: PosteriorSamples, rng: np.random.Generator) -> np.ndarray:
        peaks = self.peaks(samples, rng)
        S = len(peaks)
        m = samples.mean_field
        span = float(np.ptp(m))
        U = 0.5 * (m - m.min()) / span if span > 0 else np.zeros_like(m)
        score = 1.0 + (S - np.arange(S)) / S  # in (1, 2]: above every non-peak node
        U[peaks[::-1]] = score[::-1]  # reversed: the earliest draw peaking at a node keeps it
        return U
