"""Global waypoint control: every robot is sent to a maximiser of U over the mesh nodes.

The paper's global acquisition strategy, `x* = argmax_x U(x)` ("Active sensing via mutual
information"; U is BALD, Houlsby et al. 2011, or a baseline), made a team rule:

* **Greedy with an exclusion radius** (default): sites are picked in decreasing utility, each
  pick removing the nodes within `exclusion_radius` of it (default 0.1 x the domain's
  bounding-box diameter: 0.2 on the unit disk, about one source-width-plus-plume), so robots
  do not pile onto one site. With one field per robot `(R, n)` robot i takes the best node of
  its own field not excluded by robots 0..i-1; with one team field `(n,)` the R sites are
  assigned to the robots by minimum total travel (Hungarian assignment), so trajectories are
  short and the set of sites is unchanged. If the discs cover every node before each robot has
  a site, the remaining robots take the best not-yet-chosen nodes.
* **Greedy with fantasised observations** (`batch="fantasize"`): site i is the maximiser of
  the utility recomputed after conditioning the posterior on *fantasised* readings at sites
  0..i-1 (each the posterior predictive mean there, the "kriging believer" rule), so the batch
  spreads where the information is, not by a fixed radius (the exclusion radius still applies
  as a floor; pass 0 to rely on the fantasies alone). The controller stays free of posteriors:
  the study loop hands it `utilities` as a callable `utility(picked_nodes) -> (n,)` that does
  the conditioning (`posteriors.base.condition_on_readings`: importance resampling of the
  draws). Sites are then assigned to robots by least travel, as for a team field.
* **Greedy joint information** (`batch="joint"`, BALD arms only): site i maximises the joint
  mutual information of the readings at sites 0..i (`acquisitions/joint.py`: the entropy of
  the Gaussian-mixture predictive of the batch by Monte Carlo, minus its entropy given the
  source draw), the BatchBALD rule (Kirsch et al. 2019). The study loop hands it the callable
  `utility(picked) -> (n,)`; the exclusion radius applies as a floor, as for fantasies. Cost
  per batch: `R` evaluations of `O(n (ST)^2 (R + J))`, `J` = 16 noise draws per component.

Robots jump to their sites (waypoints are reached within one iteration).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..errors import UserInputError
from .base import (
    Controller,
    ControllerState,
    check_length,
    check_utilities,
    register_controller,
    with_positions,
)

DEFAULT_EXCLUSION = 0.1  # x domain diameter
BATCH_RULES = ("exclusion", "fantasize", "joint")


@dataclass(frozen=True)
class WaypointConfig:
    """`exclusion_radius` in domain length units (None: 0.1 x diameter; 0: distinct nodes)."""

    exclusion_radius: float | None = None
    batch: str = "exclusion"

    def __post_init__(self) -> None:
        if self.exclusion_radius is not None:
            check_length("exclusion_radius", self.exclusion_radius)
        if self.batch not in BATCH_RULES:
            raise UserInputError(
                f"unknown batch rule {self.batch!r}; known: {', '.join(BATCH_RULES)}"
            )

    def radius(self, domain) -> float:
        r = self.exclusion_radius
        return DEFAULT_EXCLUSION * domain.diameter if r is None else float(r)


def greedy_sites(U, points: np.ndarray, radius: float, n_sites: int | None = None) -> np.ndarray:
    """Node indices `(R,)`: row i's best node outside the discs of radius `radius` around the
    sites of rows < i (`U (R, n)`, `points (n, 2)`); falls back to distinct nodes, then to any.

    `U` may instead be a callable `U(picked) -> (n,)` giving row i from the sites picked so far
    (the fantasised batch rule); then `n_sites` rows are drawn."""
    lazy = callable(U)
    R = int(n_sites) if lazy else U.shape[0]
    n = len(points)
    free = np.ones(n, dtype=bool)
    unused = np.ones(n, dtype=bool)
    sites = np.empty(R, dtype=np.int64)
    for i in range(R):
        row = check_utilities(U(tuple(int(j) for j in sites[:i])), 1, n)[0] if lazy else U[i]
        pool = free if free.any() else unused if unused.any() else np.ones(n, dtype=bool)
        sites[i] = int(np.argmax(np.where(pool, row, -np.inf)))
        unused[sites[i]] = False
        free &= np.sum((points - points[sites[i]]) ** 2, axis=1) > radius**2
        free[sites[i]] = False
    return sites


@register_controller("global_waypoint")
class GlobalWaypoint(Controller):
    """Centralised: robots go to distinct high-utility nodes (greedy with exclusion)."""

    distributed = False
    Config = WaypointConfig

    @property
    def wants_fantasies(self) -> bool:
        """True when the study loop should pass a conditioning utility callable to `move`."""
        return self.config.batch == "fantasize"

    @property
    def wants_joint(self) -> bool:
        """True when the study loop should pass a joint-information utility callable."""
        return self.config.batch == "joint"

    def targets(self, state: ControllerState, utilities: np.ndarray, domain) -> np.ndarray:
        """Next positions `(R, 2)` (mesh nodes) for the team."""
        radius = self.config.radius(domain)
        if callable(utilities):
            if self.config.batch not in ("fantasize", "joint"):
                raise UserInputError("a utility callable needs batch='fantasize' or 'joint'")
            team = True
            sites = greedy_sites(utilities, domain.points, radius, state.n_robots)
        else:
            team = np.ndim(utilities) == 1
            U = check_utilities(utilities, state.n_robots, domain.n)
            sites = greedy_sites(U, domain.points, radius)
        if team and state.n_robots > 1:  # same field for all: assign sites by least travel
            cost = np.linalg.norm(state.positions[:, None] - domain.points[sites][None], axis=-1)
            rows, cols = linear_sum_assignment(cost)
            sites = sites[cols[np.argsort(rows)]]
        return domain.points[sites].copy()

    def move(self, state, utilities, domain, rng):
        return with_positions(state, self.targets(state, utilities, domain))


def independent_maxima(state: ControllerState, utilities: np.ndarray, domain) -> np.ndarray:
    """Each robot to the best node of its own field, no coordination (distributed use)."""
    U = check_utilities(utilities, state.n_robots, domain.n)
    return domain.points[np.argmax(U, axis=1)].copy()
