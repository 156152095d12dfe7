"""Nearest-first: each robot drives to the nearest unvisited node (a coverage baseline).

The informative-path-planning literature's distance-greedy baseline: no model of the source
is consulted (the utilities the study loop passes are checked and then ignored), each robot
heads for the closest place nobody has measured yet. A node is *visited* when one of the
team's readings lies within `visit_radius` of it (default 0.1 x the domain's bounding-box
diameter, the waypoint controller's exclusion radius). Every distance is geodesic, inside
Omega (`geometry.geodesic`, graph distances): a site behind a wall counts as far, and a
reading does not cover the far side of a wall.

The team picks greedily by distance: of all (robot, unvisited node) pairs the closest is
assigned first; the nodes within `visit_radius` of that site then count as visited for the
robots still to pick (two robots do not head for the same spot); repeat until every robot has
a site. A robot with no unvisited node it can reach (all covered, or none within its
`budget`) takes the reachable node farthest from the readings and the sites already taken.
Centralised (`distributed = False`): every robot knows every reading. No random numbers are
drawn. The travel options of `TravelConfig` (`speed`, `budget`, `sample_every`) apply as for
the other controllers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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

DEFAULT_VISIT_RADIUS = 0.1  # x domain diameter


@dataclass(frozen=True)
class NearestFirstConfig(TravelConfig):
    """`visit_radius` in domain length units (None: 0.1 x diameter): a node within it of a
    reading counts as visited; the travel options of `TravelConfig`."""

    visit_radius: float | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.visit_radius is not None:
            check_length("visit_radius", self.visit_radius)

    def radius(self, domain) -> float:
        r = self.visit_radius
        return DEFAULT_VISIT_RADIUS * domain.diameter if r is None else float(r)


def gap(domain, centres: np.ndarray) -> np.ndarray:
    """`(n,)`: geodesic distance from every node to the nearest of `centres (m, 2)` (inf for
    none), in chunks of centres."""
    out = np.full(domain.n, np.inf)
    geo = geodesic(domain)
    for k in range(0, len(centres), 64):
        out = np.minimum(out, geo.field(centres[k : k + 64]).min(axis=0))
    return out


@register_controller("nearest_first")
class NearestFirst(Controller):
    """Centralised: each robot to the nearest unvisited node by geodesic distance."""

    distributed = False
    Config = NearestFirstConfig

    def sites(self, state: ControllerState, domain) -> np.ndarray:
        """The team's sites, node indices `(R,)` (robot i heads for `sites[i]`)."""
        cfg, pts = self.config, domain.points
        radius = cfg.radius(domain)
        R = state.n_robots
        if cfg.budget is not None:
            allowed, dist = reachable(domain, state.positions, cfg.budget)
        else:
            dist = geodesic(domain).field(state.positions)
            allowed = np.isfinite(dist)
        near = gap(domain, state.log_x)  # distance to the nearest reading
        sites = np.full(R, -1, dtype=np.int64)
        todo = list(range(R))
        while todo:
            cand = np.where(allowed[todo] & (near > radius)[None, :], dist[todo], np.inf)
            k, j = divmod(int(np.argmin(cand)), len(pts))
            if np.isfinite(cand[k, j]):
                r = todo[k]
            else:  # nothing unvisited in reach: the reachable node farthest from what is known
                r = todo[0]
                j = int(np.argmax(np.where(allowed[r], near, -np.inf)))
            sites[r] = j
            near = np.minimum(near, gap(domain, pts[j][None]))  # the site counts as visited
            todo.remove(r)
        return sites

    def move(self, state, utilities, domain, rng):
        check_utilities(utilities, state.n_robots, domain.n)  # checked, not used
        sites = self.sites(state, domain)
        x, paths = travel_to_nodes(domain, state.positions, sites, self.config.speed)
        return with_positions(state, x, paths)
