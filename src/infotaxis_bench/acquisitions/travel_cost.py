"""Travel-aware acquisition: any acquisition's utility weighed against the distance to drive.

`travel_cost` wraps a registered acquisition (`base`, with its `base_config`) and discounts
each node by the geodesic distance `d(x)` from the nearest robot of the team (of the robots
sharing the history, for a distributed controller) to it, inside Omega (`geometry.geodesic`,
graph distances):

* `rule="per_distance"` (default): `U(x) / (d0 + d(x))`, information per unit distance; `d0`
  (`offset`, default 0.1 x the domain's diameter) keeps the robot's own neighbourhood from
  winning by dividing by nearly zero. A utility with negative values is first shifted to be
  non-negative.
* `rule="penalty"`: `U(x) - lam * d(x)`, utility minus `lam` per unit distance.

The informative-path-planning literature scores sites this way (budgeted IPP with Gaussian
processes; cost-benefit rules of multi-robot exploration). The study loop tells the wrapper
where the robots are before each call (`at(positions)`); called without positions (outside a
study) it counts travel as free and returns the base utility (`per_distance`: divided by
`d0`). It needs the mesh (`bind(domain)`), and a connected one (a study refuses another).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from ..errors import UserInputError
from ..posteriors.base import PosteriorSamples
from .base import ACQUISITIONS, Acquisition, register_acquisition

RULES = ("per_distance", "penalty")
DEFAULT_OFFSET = 0.1  # x domain diameter


@dataclass(frozen=True)
class TravelCostConfig:
    """`base` the wrapped acquisition and `base_config` its options; `rule` 'per_distance' or
    'penalty'; `lam` the penalty per unit distance (utility units); `offset` d0 of the
    per-distance rule in domain length units (None: 0.1 x diameter)."""

    base: str = "bald"
    base_config: dict = field(default_factory=dict)
    rule: str = "per_distance"
    lam: float = 1.0
    offset: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.base, str) or self.base == "travel_cost":
            raise UserInputError(
                f"base must name another registered acquisition, got {self.base!r}"
            )
        ACQUISITIONS.get(self.base)  # unknown names list the known ones
        if not isinstance(self.base_config, dict):
            raise UserInputError(f"base_config must be a dict, got {self.base_config!r}")
        if self.rule not in RULES:
            raise UserInputError(
                f"unknown travel_cost rule {self.rule!r}; known: {', '.join(RULES)}"
            )
        if not (np.isfinite(self.lam) and self.lam >= 0):
            raise UserInputError(f"lam must be a finite number >= 0, got {self.lam!r}")
        if self.offset is not None and not (np.isfinite(self.offset) and self.offset > 0):
            raise UserInputError(f"offset must be a positive finite length, got {self.offset!r}")


@register_acquisition("travel_cost")
class TravelCost(Acquisition):
    """`base`'s utility per unit travel distance, or minus `lam` per unit distance."""

    Config = TravelCostConfig
    needs_domain = True
    #: the study loop calls `at(positions)` before each call
    needs_positions: ClassVar[bool] = True
    #: a study checks the mesh is connected
    needs_travel: ClassVar[bool] = True
    wraps_another: ClassVar[bool] = True

    def __init__(self, config=None, **options) -> None:
        super().__init__(config, **options)
        self.base = ACQUISITIONS.get(self.config.base)(**self.config.base_config)
        # BALD underneath needs a forward model: so does the wrapper (checked per instance)
        self.needs_forward_model = self.base.needs_forward_model
        self.positions: np.ndarray | None = None
        self._cached: tuple[bytes, np.ndarray] | None = None

    def bind(self, domain) -> TravelCost:
        self.base.bind(domain)
        return super().bind(domain)

    def at(self, positions) -> TravelCost:
        """The positions `(R, 2)` of the robots the next utilities are for; returns self."""
        self.positions = None if positions is None else np.atleast_2d(np.asarray(positions, float))
        return self

    def distance(self) -> np.ndarray:
        """Geodesic distance `(n,)` from the nearest of the robots to every node (0 without
        positions)."""
        if self.positions is None:
            return np.zeros(self.domain.n)
        key = self.positions.tobytes()
        if self._cached is None or self._cached[0] != key:
            from ..geometry.geodesic import geodesic

            d = geodesic(self.domain).field(self.positions).min(axis=0)
            if not np.all(np.isfinite(d)):
                raise UserInputError(
                    "travel_cost: some nodes lie in a part of the mesh no robot can reach; "
                    "give a connected domain"
                )
            self._cached = (key, d)
        return self._cached[1]

    def utility(self, samples: PosteriorSamples, rng: np.random.Generator) -> np.ndarray:
        U = np.asarray(self.base(samples, rng), dtype=float)
        d = self.distance()
        if self.config.rule == "penalty":
            return U - self.config.lam * d
        d0 = self.config.offset
        d0 = DEFAULT_OFFSET * self.domain.diameter if d0 is None else float(d0)
        return (U - min(0.0, float(U.min()))) / (d0 + d)
