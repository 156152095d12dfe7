"""Robots that travel: a speed, a travel budget and readings along the path.

Every controller takes three options (`TravelConfig`), all in domain length units:

* `speed` (per iteration; None: robots reach their sites within one iteration, as the paper's
  controllers do). A robot follows the shortest path inside Omega (`geometry.geodesic`) to its
  site and, if the site is farther than `speed`, stops where it is when the iteration ends and
  measures there; the next iteration plans again from that point. Gradient ascent's step
  length becomes `speed`. With a speed, waypoint sites are assigned to robots by least
  geodesic travel (else by straight-line distance, as before).
* `budget` (per robot and iteration): only sites within that travel distance of a robot are
  its candidates; gradient ascent's step is capped by it.
* `sample_every`: readings also taken along the path, every `sample_every` of distance
  travelled (a moving sensor), added to the team's readings with the end-of-iteration one.

With none of them set nothing changes: the same sites, the same positions, the same random
draws. The path a robot drove is kept in `ControllerState.paths` whatever the options (the
study records it and its length).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import UserInputError
from ..geometry.geodesic import advance, geodesic
from .base import check_length

ERR_BUDGET_NONE = (
    "robot {r} at {x} has no site within its travel budget {budget} (the nearest node is "
    "{near:.4g} away); give a larger budget"
)


@dataclass(frozen=True)
class TravelConfig:
    """`speed` (per iteration), `budget` (per robot and iteration) and `sample_every` (the
    spacing of readings along the path), in domain length units; None: off."""

    speed: float | None = None
    budget: float | None = None
    sample_every: float | None = None

    def __post_init__(self) -> None:
        for name in ("speed", "budget", "sample_every"):
            v = getattr(self, name)
            if v is not None:
                check_length(name, v, allow_zero=False)

    @property
    def travels(self) -> bool:
        """Whether any travel option is set (what needs a connected mesh)."""
        return self.speed is not None or self.budget is not None or self.sample_every is not None


def reachable(domain, x: np.ndarray, budget: float) -> tuple[np.ndarray, np.ndarray]:
    """`(allowed (R, n), distances (R, n))`: the nodes within `budget` of each robot by
    geodesic (graph) distance; refuses a robot that reaches none."""
    dist = geodesic(domain).field(x)
    allowed = dist <= budget
    empty = np.flatnonzero(~allowed.any(axis=1))
    if len(empty):
        r = int(empty[0])
        raise UserInputError(
            ERR_BUDGET_NONE.format(
                r=r, x=np.round(x[r], 6).tolist(), budget=budget, near=float(dist[r].min())
            )
        )
    return allowed, dist


def travel_to_nodes(
    domain, x: np.ndarray, sites: np.ndarray, speed: float | None, alive=None
) -> tuple[np.ndarray, list[np.ndarray | None]]:
    """New positions `(R, 2)` and driven paths of robots at `x` heading for nodes `sites`:
    the whole way without a speed (positions are then exactly the nodes), else at most
    `speed` of it. Robots not `alive` stay put. A path is None where the node lies in a part
    of the mesh the robot cannot reach (only without travel options, which refuse such meshes)."""
    R = len(x)
    alive = np.ones(R, dtype=bool) if alive is None or len(alive) == 0 else np.asarray(alive)
    new = domain.points[sites].copy()
    new[~alive] = x[~alive]
    paths: list[np.ndarray | None] = [x[r][None].copy() for r in range(R)]
    go = np.flatnonzero(alive)
    if len(go) == 0:
        return new, paths
    for r, p in zip(go, geodesic(domain).paths(x[go], sites[go], strict=False), strict=True):
        if p is not None and speed is not None:
            p = advance(p, speed)
            new[r] = p[-1]
        paths[r] = p
    return new, paths


def route_paths(domain, x: np.ndarray, y: np.ndarray) -> list[np.ndarray | None]:
    """Paths from `x` to arbitrary points `y` inside Omega (a straight step where it stays
    inside, else around the walls); None where `y` cannot be reached."""
    try:
        return geodesic(domain).route(x, y)
    except UserInputError:  # a disconnected mesh: record no path rather than a wrong one
        return [None] * len(x)
