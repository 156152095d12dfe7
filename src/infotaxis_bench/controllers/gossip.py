"""Distributed CNWF-BALD with local history fusion (the paper's Algorithm 2, "gossip").

Every robot keeps its own history `D_i` and, once per iteration, exchanges with its neighbours
`H_i = {j != i : |x_i - x_j| < r_c}` (paper Eq. neighbor_def): single hop and synchronous,

    D_i^(k+1) = D_i^(k)  u  {d_i^(k)}  u  U_{j in H_i} ( D_j^(k) u {d_j^(k)} ),

built from the histories *before* this round, so information travels at most one hop per
iteration (causality). Each robot then computes its own posterior and utility (by the study
runner, from `histories(state)`) and moves by a local policy: information-gradient ascent
(default) or its own waypoint (`global_waypoint` without team coordination: each robot to the
maximiser of its own field; it cannot see the others' choices). Histories only grow.

Options (robustness studies): `drop_prob` loses each directed message j -> i independently;
`failure_prob` makes each working robot fail at the start of a round with that probability,
`failed` lists robots that fail at the start of round `fail_at` (default 0: failed from the
start; `fail_at = 3` gives readings at k = 0, 1, 2 and none from k = 3 on). A failed robot stops sensing, sending, receiving
and moving; its history is frozen. With both probabilities 0 the controller draws no random
numbers, so a run with `r_c = inf` reproduces the centralised one draw for draw.

`line_of_sight=True` makes walls block radio: i and j are neighbours only if also the straight
segment between them stays inside Omega (`Geodesic.sees`, the test string pulling uses).

Default `r_c` = 0.35 x the domain's bounding-box diameter (0.7 on the unit disk): with 5 robots
spread uniformly over the disk a robot then hears from about half of the team each round
(48 % measured), the paper's "about 50 % at lag 0".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import UserInputError
from ..geometry.geodesic import geodesic
from .base import (
    Controller,
    ControllerState,
    check_fraction,
    check_length,
    register_controller,
    with_positions,
)
from .gradient import GradientAscent, check_step_options
from .travel import TravelConfig, route_paths, travel_to_nodes
from .waypoint import independent_maxima

DEFAULT_RC = 0.35  # x domain diameter
POLICIES = ("gradient_ascent", "global_waypoint")


@dataclass(frozen=True)
class GossipConfig(TravelConfig):
    """`r_c` communication radius (None: 0.35 x diameter; `inf`: all-to-all; 0: nobody);
    `line_of_sight` (walls block radio: a link also needs the straight segment inside Omega);
    `policy` the local control policy; `dt` its step for gradient ascent (None: 0.1 x
    diameter); `drop_prob`, `failure_prob` in [0, 1]; `failed` robot indices that fail at the
    start of round `fail_at` (0: from the start); the travel options of `TravelConfig`
    (`speed` is gradient ascent's step, given instead of `dt`)."""

    r_c: float | None = None
    line_of_sight: bool = False
    policy: str = "gradient_ascent"
    dt: float | None = None
    drop_prob: float = 0.0
    failure_prob: float = 0.0
    failed: tuple[int, ...] = ()
    fail_at: int = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.r_c is not None:
            check_length("r_c", self.r_c, allow_inf=True)
        if not isinstance(self.line_of_sight, bool | np.bool_):
            raise UserInputError(f"line_of_sight must be True or False, got {self.line_of_sight!r}")
        if self.policy not in POLICIES:
            raise UserInputError(
                f"unknown gossip policy {self.policy!r}; known: {', '.join(POLICIES)}"
            )
        check_step_options(self.dt, self.speed)
        check_fraction("drop_prob", self.drop_prob)
        check_fraction("failure_prob", self.failure_prob)
        failed = tuple(np.atleast_1d(self.failed).tolist()) if np.ndim(self.failed) < 2 else ()
        if np.ndim(self.failed) > 1 or not all(
            isinstance(i, int) and not isinstance(i, bool) and i >= 0 for i in failed
        ):
            raise UserInputError(f"failed must list robot indices >= 0, got {self.failed!r}")
        object.__setattr__(self, "failed", tuple(int(i) for i in failed))
        if not (
            isinstance(self.fail_at, int | np.integer)
            and not isinstance(self.fail_at, bool)
            and self.fail_at >= 0
        ):
            raise UserInputError(f"fail_at must be an iteration index >= 0, got {self.fail_at!r}")
        object.__setattr__(self, "fail_at", int(self.fail_at))

    def radius(self, domain) -> float:
        return DEFAULT_RC * domain.diameter if self.r_c is None else float(self.r_c)


def neighbours(positions: np.ndarray, r_c: float, alive: np.ndarray, sight=None) -> np.ndarray:
    """`(R, R)` bool: `[i, j]` when j != i, both working and `|x_i - x_j| < r_c` (and, with a
    `sight` (`Geodesic`), the segment from x_i to x_j stays inside Omega)."""
    d2 = np.sum((positions[:, None, :] - positions[None, :, :]) ** 2, axis=-1)
    A = d2 < r_c**2 if np.isfinite(r_c) else np.ones(d2.shape, dtype=bool)
    np.fill_diagonal(A, False)
    A &= alive[:, None] & alive[None, :]
    if sight is not None:
        for i in range(len(A)):
            js = np.flatnonzero(A[i, i + 1 :]) + i + 1
            if len(js):
                A[i, js] = A[js, i] = sight.sees(positions[i], positions[js])
    return A


@register_controller("gossip")
class Gossip(Controller):
    """Distributed: per-robot histories fused with neighbours once per iteration."""

    distributed = True
    Config = GossipConfig

    def __init__(self, config=None, **options) -> None:
        super().__init__(config, **options)
        c = self.config
        self._ascent = GradientAscent(dt=c.dt, speed=c.speed, budget=c.budget)

    def _initial_alive(self, n_robots: int) -> np.ndarray:
        alive = np.ones(n_robots, dtype=bool)
        bad = [i for i in self.config.failed if i >= n_robots]
        if bad:
            raise UserInputError(
                f"failed lists robot(s) {bad} but the team has {n_robots} robots "
                f"(indices 0..{n_robots - 1})"
            )
        if self.config.fail_at == 0:
            alive[list(self.config.failed)] = False
        return alive

    def init(self, positions, domain, rng):
        state = super().init(positions, domain, rng)
        state.comm = np.zeros((state.n_robots, state.n_robots), dtype=bool)
        state.comm_radius = self.config.radius(domain)  # resolved here: share() has no domain
        if self.config.line_of_sight:
            state.comm_sight = geodesic(domain)
        return state

    def _update_alive(self, state: ControllerState, rng: np.random.Generator) -> np.ndarray:
        alive = state.alive.copy()
        if self.config.fail_at and state.iteration == self.config.fail_at:
            alive[list(self.config.failed)] = False
        if self.config.failure_prob > 0:
            alive &= rng.random(len(alive)) >= self.config.failure_prob
        return alive

    def _exchange(self, state, held, alive, rng):
        if state.comm_radius is None:
            raise UserInputError("gossip state has no communication radius; create it with init()")
        A = neighbours(state.positions, state.comm_radius, alive, state.comm_sight)
        if self.config.drop_prob > 0:
            A &= rng.random(A.shape) >= self.config.drop_prob
        # i gets j's whole pre-round history plus j's new reading: a boolean matrix product
        received = (A.astype(np.float32) @ held.astype(np.float32)) > 0
        return held | received, A

    def move(self, state, utilities, domain, rng):
        if self.config.policy == "gradient_ascent":
            x = self._ascent.targets(state, utilities, domain)
            return with_positions(state, x, route_paths(domain, state.positions, x))
        sites = independent_maxima(state, utilities, domain, self.config.budget)
        x, paths = travel_to_nodes(domain, state.positions, sites, self.config.speed, state.alive)
        return with_positions(state, x, paths)
