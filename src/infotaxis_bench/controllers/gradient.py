"""Information-gradient ascent: `x <- x + dt * grad U(x) / |grad U(x)|`.

The paper's local policy (Methods; Algorithm 1, "CNWF-BALD"): `P(x, D) = grad U / gamma` with
the "friction" `gamma = 1 / |grad U|`. Taken literally that gives `|grad U| grad U`; we follow
the normalised reading the issue specifies (the friction cancels the gradient's magnitude), so
every robot moves a fixed distance `dt` per iteration up the information gradient (infotaxis
in the sense of Barbieri et al. 2011 and Julian et al. 2014; U is BALD, Houlsby et al. 2011, or
a baseline).

* `grad U` is the recovered (area-averaged, Zienkiewicz-Zhu style) nodal gradient of the P1
  field U (`Domain.nodal_gradient`), interpolated at the robot: smoother than the piecewise-
  constant P1 gradient, so robots do not chatter on cell edges.
* A zero gradient (U locally flat to round-off) leaves the robot where it is.
* Robots stay inside Omega, walls included: the step is checked at sub-points no farther apart
  than half the shortest boundary edge (thinner than any wall the mesh resolves); where it first
  leaves Omega, that point is projected back inside (`Domain.project_inside`), so the robot
  stops at, and slides along, the wall it hit instead of tunnelling through it.
* Default `dt` = 0.1 x the domain's bounding-box diameter (0.2 on the unit disk, 0.6 in the
  6 x 4 hallway), about twice the source width on the disk.
* Travel options (`controllers/travel.py`): `speed` is the step length (give it or `dt`, not
  both); `budget` caps the step; `sample_every` adds readings along it. The step driven is
  recorded as the robot's path.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import UserInputError
from .base import (
    Controller,
    ControllerState,
    check_length,
    check_utilities,
    register_controller,
    with_positions,
)
from .travel import TravelConfig, route_paths

DEFAULT_DT = 0.1  # x domain diameter


def check_step_options(dt, speed) -> None:
    if dt is not None:
        check_length("dt", dt, allow_zero=False)
    if dt is not None and speed is not None:
        raise UserInputError(
            f"give the step length as dt or as speed, not both (got dt={dt!r}, speed={speed!r})"
        )


def step_length(dt, speed, budget, domain) -> float:
    """The step per iteration: `speed`, else `dt`, else 0.1 x diameter; at most `budget`."""
    step = speed if speed is not None else dt
    step = DEFAULT_DT * domain.diameter if step is None else float(step)
    return step if budget is None else min(step, float(budget))


@dataclass(frozen=True)
class GradientConfig(TravelConfig):
    """`dt` step length per iteration in domain length units (None: 0.1 x diameter; `speed`
    is the same length under its travel name); the travel options of `TravelConfig`."""

    dt: float | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        check_step_options(self.dt, self.speed)

    def step(self, domain) -> float:
        return step_length(self.dt, self.speed, self.budget, domain)


def wall_substep(domain) -> float:
    """Sub-point spacing for the wall check: half the shortest boundary edge."""
    be = domain.boundary_edges
    lengths = np.linalg.norm(domain.points[be[:, 0]] - domain.points[be[:, 1]], axis=1)
    return 0.5 * float(lengths.min())


def utility_gradient(U: np.ndarray, x: np.ndarray, domain) -> np.ndarray:
    """Recovered gradient of each robot's field `U (R, n)` at its position `x (R, 2)` -> `(R, 2)`
    (positions inside Omega)."""
    g = domain.nodal_gradient(U)  # (R, n, 2)
    cells, bary = domain.locate(x)
    nodes = domain.triangles[cells]  # (R, 3)
    return np.einsum("rk,rkd->rd", bary, g[np.arange(len(x))[:, None], nodes])


def safe_step(x: np.ndarray, direction: np.ndarray, dt: float, domain) -> np.ndarray:
    """`x + dt * direction` for unit `direction (R, 2)`, stopped at the first wall crossed."""
    m = max(1, int(np.ceil(dt / wall_substep(domain))))
    frac = np.arange(1, m + 1) / m
    pts = x[:, None, :] + dt * frac[None, :, None] * direction[:, None, :]  # (R, m, 2)
    inside = domain.contains(pts.reshape(-1, 2)).reshape(len(x), m)
    out = pts[:, -1].copy()
    hit = np.flatnonzero(~inside.all(axis=1))
    if len(hit):
        first = np.argmin(inside[hit], axis=1)  # index of the first sub-point outside
        back = domain.project_inside(pts[hit, first])
        last_in = np.where((first > 0)[:, None], pts[hit, np.maximum(first - 1, 0)], x[hit])
        ok = domain.contains(back)
        out[hit] = np.where(ok[:, None], back, last_in)
    return out


@register_controller("gradient_ascent")
class GradientAscent(Controller):
    """Centralised information-gradient ascent (every robot follows its own or the team field)."""

    distributed = False
    Config = GradientConfig

    def targets(self, state: ControllerState, utilities: np.ndarray, domain) -> np.ndarray:
        """Next positions `(R, 2)`; robots flagged dead in `state.alive` stay put."""
        U = check_utilities(utilities, state.n_robots, domain.n)
        x = state.positions
        g = utility_gradient(U, x, domain)
        norm = np.linalg.norm(g, axis=1)
        # flat: below any meaningful slope, above the round-off of a constant's gradient
        flat = norm <= 1e-10 * np.abs(U).max(axis=1) / domain.diameter
        move = ~flat & state.alive
        new = x.copy()
        if move.any():
            d = g[move] / norm[move, None]
            new[move] = safe_step(x[move], d, self.config.step(domain), domain)
        return new

    def move(self, state, utilities, domain, rng):
        x = self.targets(state, utilities, domain)
        return with_positions(state, x, route_paths(domain, state.positions, x))
