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

By default robots reach their sites within one iteration; the path each drove (the
shortest one inside Omega) is recorded. With `speed`, `budget` or `sample_every`
(`controllers/travel.py`) they travel: at most `speed` per iteration, to sites within `budget`
only, reading along the way; with a speed, sites are assigned by least geodesic travel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from ..errors import UserInputError
from ..geometry.geodesic import geodesic
from .base import (
    Controller,
    ControllerState,
    check_length,
    check_utilities,
    register_controller,
    with_positions,
)
from .travel import TravelConfig, reachable, travel_to_nodes

DEFAULT_EXCLUSION = 0.1  # x domain diameter
BATCH_RULES = ("exclusion", "fantasize", "joint")


@dataclass(frozen=True)
class WaypointConfig(TravelConfig):
    """`exclusion_radius` in domain length units (None: 0.1 x diameter; 0: distinct nodes);
    `batch` the team rule; the travel options of `TravelConfig`."""

    exclusion_radius: float | None = None
    batch: str = "exclusion"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.exclusion_radius is not None:
            check_length("exclusion_radius", self.exclusion_radius)
        if self.batch not in BATCH_RULES:
            raise UserInputError(
                f"unknown batch rule {self.batch!r}; known: {', '.join(BATCH_RULES)}"
            )

    def radius(self, domain) -> float:
        r = self.exclusion_radius
        return DEFAULT_EXCLUSION * domain.diameter if r is None else float(r)


def greedy_sites(
    U, points: np.ndarray, radius: float, n_sites: int | None = None, allowed=None
) -> np.ndarray:
    """Node indices `(R,)`: row i's best node outside the discs of radius `radius` around the
    sites of rows < i (`U (R, n)`, `points (n, 2)`); falls back to distinct nodes, then to any.

    `U` may instead be a callable `U(picked) -> (n,)` giving row i from the sites picked so far
    (the fantasised batch rule); then `n_sites` rows are drawn. `allowed (R, n)`: row i picks
    among its allowed nodes only (a travel budget), each row holding at least one."""
    lazy = callable(U)
    R = int(n_sites) if lazy else U.shape[0]
    n = len(points)
    free = np.ones(n, dtype=bool)
    unused = np.ones(n, dtype=bool)
    sites = np.empty(R, dtype=np.int64)
    for i in range(R):
        row = check_utilities(U(tuple(int(j) for j in sites[:i])), 1, n)[0] if lazy else U[i]
        ok = np.ones(n, dtype=bool) if allowed is None else allowed[i]
        pool = free & ok
        if not pool.any():
            pool = unused & ok if (unused & ok).any() else ok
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

    def sites(self, state: ControllerState, utilities: np.ndarray, domain) -> np.ndarray:
        """The team's sites, node indices `(R,)` (robot i heads for `sites[i]`)."""
        cfg = self.config
        radius = cfg.radius(domain)
        allowed = dist = None
        if cfg.budget is not None:  # only the sites a robot can reach are its candidates
            allowed, dist = reachable(domain, state.positions, cfg.budget)
        elif cfg.speed is not None:
            dist = geodesic(domain).field(state.positions)
        if callable(utilities):
            if cfg.batch not in ("fantasize", "joint"):
                raise UserInputError("a utility callable needs batch='fantasize' or 'joint'")
            team = True
            sites = greedy_sites(utilities, domain.points, radius, state.n_robots, allowed)
        else:
            team = np.ndim(utilities) == 1
            U = check_utilities(utilities, state.n_robots, domain.n)
            sites = greedy_sites(U, domain.points, radius, allowed=allowed)
        # same field for all: assign sites by least travel (a budget already tied each site to
        # the robot that can reach it)
        if team and state.n_robots > 1 and allowed is None:
            if dist is not None:  # travelling robots: by the path inside Omega
                cost = dist[:, sites]
            else:
                cost = np.linalg.norm(
                    state.positions[:, None] - domain.points[sites][None], axis=-1
                )
            rows, cols = linear_sum_assignment(cost)
            sites = sites[cols[np.argsort(rows)]]
        return sites

    def targets(self, state: ControllerState, utilities: np.ndarray, domain) -> np.ndarray:
        """The team's sites as positions `(R, 2)` (mesh nodes)."""
        return domain.points[self.sites(state, utilities, domain)].copy()

    def move(self, state, utilities, domain, rng):
        sites = self.sites(state, utilities, domain)
        x, paths = travel_to_nodes(domain, state.positions, sites, self.config.speed)
        return with_positions(state, x, paths)


def independent_maxima(
    state: ControllerState, utilities: np.ndarray, domain, budget: float | None = None
) -> np.ndarray:
    """Each robot's site, the best node of its own field, no coordination (distributed use);
    within `budget` of it when one is given. Node indices `(R,)`."""
    U = check_utilities(utilities, state.n_robots, domain.n)
    if budget is not None:
        allowed, _ = reachable(domain, state.positions, budget)
        U = np.where(allowed, U, -np.inf)
    return np.argmax(U, axis=1)
