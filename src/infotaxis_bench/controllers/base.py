"""The controller contract: explicit state, `init -> share -> (posterior, utility) -> move`.

A controller turns per-robot utility fields into next positions and owns who knows which
reading (the paper's Algorithms 1 and 2). Its state is an explicit dataclass (Optax-style
`init`/`update`), so a run can be logged and replayed; `share` and `move` return a new state
and never modify the one passed in. One iteration k of a study:

    state = ctrl.share(state, readings_at(state.positions), sigma, rng)   # sensing + comms
    U = [acquisition(posterior(history)) for history in ctrl.histories(state)]
    state = ctrl.move(state, U, domain, rng)                               # control update

Centralised controllers put every reading into one shared history (all `histories[i]` are the
same object); the distributed one (`gossip`) keeps one per robot (robots holding the same
readings share one object). Readings carry the id
`(iteration, robot)`; who knows what is a boolean matrix `known (R, M)` over the log of all
readings (row i = the set of ids robot i holds), so unions are vectorised and never duplicate.
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from ..config import Configurable
from ..errors import UserInputError
from ..registry import Registry
from ..sensing import Observations

ERR_ZERO_ROBOTS = "a team needs at least one robot: got positions of shape {shape}, expected (R, 2)"
ERR_OUTSIDE = (
    "{k} robot position(s) lie outside the domain, e.g. robot {i} at {x}; expected points inside "
    "Omega (move them in with Domain.project_inside)"
)


@dataclass
class ControllerState:
    """Positions, histories and the reading log of a team of `R` robots.

    `positions (R, 2)`; `histories` one `Observations` per robot (centralised: one shared
    object); `iteration` the number of completed share rounds; `alive (R,)`; the log of all
    readings `log_x (M, 2)`, `log_d (M,)`, `log_id (M, 2)` = (iteration, robot); `known (R, M)`
    which log entries each robot holds; `comm (R, R)` the messages delivered in the last round
    (`comm[i, j]`: i received j's), `comm_radius` and `comm_sight` (distributed controllers;
    the second, when set, a `Geodesic` whose `sees` decides line of sight); `sigma` the
    sensor noise of the readings; `paths` the polylines `(P_r, 2)` the robots drove in the last
    move, from their previous positions to these (None: not recorded by the controller; an
    entry None: no path inside Omega, a disconnected mesh).
    """

    positions: np.ndarray
    histories: list[Observations]
    iteration: int = 0
    alive: np.ndarray = field(default_factory=lambda: np.ones(0, dtype=bool))
    log_x: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    log_d: np.ndarray = field(default_factory=lambda: np.zeros(0))
    log_id: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    known: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))
    comm: np.ndarray | None = None
    comm_radius: float | None = None
    comm_sight: object | None = None
    sigma: float = 0.02
    paths: list | None = None

    @property
    def n_robots(self) -> int:
        return len(self.positions)


def check_positions(positions, domain) -> np.ndarray:
    """Validated copy `(R, 2)`, R >= 1, finite, inside Omega (else `UserInputError`)."""
    x = np.asarray(positions, dtype=float)
    if x.ndim != 2 or x.shape[1] != 2 or len(x) == 0:
        raise UserInputError(ERR_ZERO_ROBOTS.format(shape=x.shape))
    if not np.all(np.isfinite(x)):
        raise UserInputError("robot positions contain NaN or infinite values")
    inside = domain.contains(x)
    if not np.all(inside):
        i = int(np.flatnonzero(~inside)[0])
        raise UserInputError(ERR_OUTSIDE.format(k=int((~inside).sum()), i=i, x=x[i].tolist()))
    return x.copy()


def check_utilities(utilities, n_robots: int, n_nodes: int) -> np.ndarray:
    """Utilities as `(R, n)` (a team field `(n,)` is broadcast to every robot)."""
    U = np.asarray(utilities, dtype=float)
    if U.shape == (n_nodes,):
        U = np.broadcast_to(U, (n_robots, n_nodes))
    if U.shape != (n_robots, n_nodes):
        raise UserInputError(
            f"utilities must have shape ({n_nodes},) or ({n_robots}, {n_nodes}) "
            f"(one field on the mesh nodes, or one per robot), got {U.shape}"
        )
    if not np.all(np.isfinite(U)):
        raise UserInputError("utilities contain NaN or infinite values")
    return U


def with_positions(
    state: ControllerState, positions: np.ndarray, paths: list | None = None
) -> ControllerState:
    """A copy of `state` with new positions and the paths driven to them (the other fields
    shared, they are not mutated)."""
    return dataclasses.replace(state, positions=np.asarray(positions, dtype=float), paths=paths)


def check_fraction(what: str, v) -> None:
    if not (isinstance(v, int | float | np.number) and 0.0 <= v <= 1.0):
        raise UserInputError(f"{what} must be a probability in [0, 1], got {v!r}")


def check_length(what: str, v, allow_zero: bool = True, allow_inf: bool = False) -> None:
    ok = isinstance(v, int | float | np.number) and not isinstance(v, bool) and not np.isnan(v)
    ok = ok and (v >= 0 if allow_zero else v > 0) and (allow_inf or np.isfinite(v))
    if not ok:
        kind = "non-negative" if allow_zero else "positive"
        raise UserInputError(
            f"{what} must be a {kind}{'' if allow_inf else ' finite'} length, got {v!r}"
        )


class Controller(Configurable, ABC):
    """Base class. Subclasses set `name`, `distributed`, `Config` and implement `move`;
    distributed ones override `_exchange` (who learns which new reading)."""

    kind: ClassVar[str] = "controller"
    distributed: ClassVar[bool] = False

    # ---- state ----------------------------------------------------------------------------
    def init(self, positions: np.ndarray, domain, rng: np.random.Generator) -> ControllerState:
        """Initial state for robots at `positions (R, 2)` inside Omega, with empty histories."""
        x = check_positions(positions, domain)
        R = len(x)
        empty = Observations.empty()
        return ControllerState(
            positions=x,
            histories=[empty] * R,
            alive=self._initial_alive(R),
            known=np.zeros((R, 0), dtype=bool),
        )

    def _initial_alive(self, n_robots: int) -> np.ndarray:
        return np.ones(n_robots, dtype=bool)

    def share(
        self,
        state: ControllerState,
        readings: np.ndarray,
        sigma: float,
        rng: np.random.Generator,
        along: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> ControllerState:
        """The robots have just measured `readings (R,)` at `state.positions`: record them and
        run this round's communication; returns the new state (iteration + 1). `along`:
        readings taken on the way, `(x (m, 2), d (m,), robot (m,))`, shared like the others
        (a failed robot's are dropped)."""
        R = state.n_robots
        d = np.asarray(readings, dtype=float)
        if d.shape != (R,):
            raise UserInputError(f"expected one reading per robot, shape ({R},), got {d.shape}")
        if not np.all(np.isfinite(d)):
            raise UserInputError("readings contain NaN or infinite values")
        if not (isinstance(sigma, int | float | np.number) and sigma > 0):
            raise UserInputError(f"sensor noise sigma must be positive, got {sigma!r}")
        alive = self._update_alive(state, rng)
        senders = np.flatnonzero(alive)
        xs, ds, who = state.positions[senders], d[senders], senders
        if along is not None:
            ax, ad, ar = (np.asarray(a) for a in along)
            m = len(ar)
            if ax.shape != (m, 2) or ad.shape != (m,) or not np.all((ar >= 0) & (ar < R)):
                raise UserInputError(
                    f"readings along the way must be x (m, 2), d (m,), robot (m,) with robots "
                    f"in 0..{R - 1}, got shapes {ax.shape}, {ad.shape}, {ar.shape}"
                )
            if not np.all(np.isfinite(ad)):
                raise UserInputError("readings along the way contain NaN or infinite values")
            keep = alive[ar.astype(np.int64)]
            xs = np.vstack([xs, ax[keep]])
            ds = np.concatenate([ds, ad[keep]])
            who = np.concatenate([senders, ar[keep].astype(np.int64)])
        k = state.iteration
        new_id = np.column_stack([np.full(len(who), k), who]).astype(np.int64)
        # robot j holds its own new readings; the others learn them through _exchange
        own = np.zeros((R, len(who)), dtype=bool)
        own[who, np.arange(len(who))] = True
        held = np.hstack([state.known, own])  # (R, M + new): before this round's messages
        known, comm = self._exchange(state, held, alive, rng)
        new = dataclasses.replace(
            state,
            iteration=k + 1,
            alive=alive,
            log_x=np.vstack([state.log_x, xs]),
            log_d=np.concatenate([state.log_d, ds]),
            log_id=np.vstack([state.log_id, new_id]),
            known=known,
            comm=comm,
            sigma=float(sigma),
        )
        new.histories = self._build_histories(new)
        return new

    def _update_alive(self, state: ControllerState, rng: np.random.Generator) -> np.ndarray:
        return state.alive.copy()

    def _exchange(
        self,
        state: ControllerState,
        held: np.ndarray,
        alive: np.ndarray,
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Centralised: every reading reaches every robot (a shared history)."""
        R = len(alive)
        return np.ones_like(held), ~np.eye(R, dtype=bool)

    def _build_histories(self, state: ControllerState) -> list[Observations]:
        """One `Observations` per distinct row of `known`: robots that hold the same readings
        share one object (all of them when centralised), so a caller can group by identity
        and compute each posterior once."""
        known, sigma = state.known, state.sigma
        if known.all():
            obs = Observations(state.log_x, state.log_d, sigma)
            return [obs] * state.n_robots
        rows, inverse = np.unique(known, axis=0, return_inverse=True)
        objs = [Observations(state.log_x[row], state.log_d[row], sigma) for row in rows]
        return [objs[j] for j in np.asarray(inverse).reshape(-1)]

    def histories(self, state: ControllerState) -> list[Observations]:
        """Per-robot histories (what each robot conditions its posterior on)."""
        return list(state.histories)

    def known_ids(self, state: ControllerState, robot: int) -> set[tuple[int, int]]:
        """The ids `(iteration, robot)` of the readings `robot` holds."""
        return {tuple(map(int, r)) for r in state.log_id[state.known[robot]]}

    def knowledge_fraction(
        self, state: ControllerState, n_iterations: int | None = None
    ) -> np.ndarray:
        """`(R, K)`: fraction of iteration k's readings that have reached robot i (NaN for an
        iteration with no readings, e.g. not yet run). `K` defaults to `state.iteration`."""
        K = state.iteration if n_iterations is None else int(n_iterations)
        if K < 0:
            raise UserInputError(f"n_iterations must be >= 0, got {n_iterations}")
        out = np.full((state.n_robots, K), np.nan)
        it = state.log_id[:, 0]
        for k in range(K):
            cols = it == k
            if cols.any():
                out[:, k] = state.known[:, cols].mean(axis=1)
        return out

    # ---- control ----------------------------------------------------------------------------
    @abstractmethod
    def move(
        self,
        state: ControllerState,
        utilities: np.ndarray,
        domain,
        rng: np.random.Generator,
    ) -> ControllerState:
        """New state with positions inside Omega, from utilities `(R, n)` (one field per robot)
        or `(n,)` (one team field)."""


CONTROLLERS: Registry[type[Controller]] = Registry("controller")


#: class decorator: register a `Controller` subclass under a name (sets `cls.name`)
register_controller = CONTROLLERS.register_named


def get_controller(name: str, **config) -> Controller:
    """Build a registered controller; unknown names and options list the known ones."""
    return CONTROLLERS.get(name)(**config)


def available_controllers() -> list[str]:
    return CONTROLLERS.names()
