"""The posterior contract: `(surrogate, observations) -> PosteriorSamples`.

Acquisitions see only `PosteriorSamples`, never a model's internals (BoTorch's
model/posterior split). Two-level draws: `source[s]` is the s-th source draw, `field[s, t]`
the t-th forward-model draw for that source (BALD's second term needs the grouping).
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from ..config import Configurable
from ..registry import Registry
from ..sensing import Observations


@runtime_checkable
class Predictive(Protocol):
    """A closed-form predictive of the noise-free field at each node: a Gaussian mixture over
    hypotheses with `weights (H,)`, `mean (H, n)`, `var (H, n)` (a reading adds the sensor
    noise `sigma`). The Gaussian `exact` posterior carries one; acquisitions use it when
    present (BALD's estimator 'exact', the mixture variance) instead of Monte Carlo."""

    weights: np.ndarray
    mean: np.ndarray
    var: np.ndarray


@dataclass
class PosteriorSamples:
    """`source (S, n)` source draws, `field (S, T, n)` field draws; `sigma` the sensor noise.

    `predictive` optionally carries a closed-form `Predictive`. `info` carries diagnostics;
    the keys the rest of the bench reads are:

    - `converged (S, T)` bool: which field draws' forward solves converged (absent: all did);
      the trial loop stores their conjunction per iteration;
    - `posterior`: a posterior state; if it has `mean_source()`, the trial loop and
      `evaluate` take the exact posterior mean from it instead of the mean of the S draws
      (and `map_flow()`, if present, gives `evaluate` the MAP flow).

    Other keys are per-posterior diagnostics (documented by each posterior).
    """

    source: np.ndarray
    field: np.ndarray
    sigma: float
    predictive: Predictive | None = None
    info: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.source = np.asarray(self.source, dtype=float)
        self.field = np.asarray(self.field, dtype=float)
        if self.source.ndim != 2 or self.field.ndim != 3:
            raise ValueError(
                f"expected source (S, n) and field (S, T, n), got {self.source.shape} and {self.field.shape}"
            )
        S, n = self.source.shape
        if self.field.shape[0] != S or self.field.shape[2] != n:
            raise ValueError(f"field {self.field.shape} does not match source {self.source.shape}")

    @property
    def mean_source(self) -> np.ndarray:
        return self.source.mean(axis=0)

    @property
    def mean_field(self) -> np.ndarray:
        return self.field.mean(axis=(0, 1))


class Posterior(Configurable, ABC):
    """Draws `PosteriorSamples` for a surrogate conditioned on observations. Options are the
    fields of the class' `Config` dataclass (`config.Configurable`): `get_posterior(name,
    **options)` refuses unknown keys listing the known ones."""

    name: str = ""
    kind = "posterior"

    def check(self, surrogate) -> None:
        """Refuse, with a `UserInputError` saying what is needed, a surrogate this posterior
        cannot serve (called before a study runs, so a mismatch fails before any trial). The
        default serves every surrogate."""

    @abstractmethod
    def sample(
        self,
        surrogate,
        obs: Observations,
        n_source: int,
        n_field: int,
        rng: np.random.Generator,
    ) -> PosteriorSamples: ...


POSTERIORS: Registry[type[Posterior]] = Registry("posterior")

# The posterior a surrogate gets when a study arm or an `evaluate` entry names none: the exact
# surrogate's is the exact posterior by sequential Monte Carlo (since 2026-12-18; before, the
# conjugate Gaussian reference, now named `gaussian`), the learned surrogates draw with dropout
# held active.
DEFAULT_POSTERIOR = {"exact": "smc", "cnwf": "mc_dropout", "transformer": "mc_dropout"}


def default_posterior(surrogate: str) -> str:
    return DEFAULT_POSTERIOR.get(surrogate, "mc_dropout")


def check_draw_counts(n_source, n_field) -> None:
    """Refuse draw counts that are not positive integers (every posterior's `sample`)."""
    from ..errors import UserInputError

    for what, v in (("n_source", n_source), ("n_field", n_field)):
        if not (isinstance(v, int | np.integer) and not isinstance(v, bool) and v >= 1):
            raise UserInputError(f"{what} must be a positive integer, got {v!r}")


def check_request(surrogate, obs, n_source, n_field) -> None:
    """The checks every posterior's `sample` makes before any work: observations of the right
    type, draw counts positive integers, every reading inside the surrogate's domain."""
    from ..errors import UserInputError

    if not isinstance(obs, Observations):
        raise UserInputError(f"expected an Observations instance, got {type(obs).__name__}")
    check_draw_counts(n_source, n_field)
    if len(obs) and surrogate.domain is not None:
        surrogate.domain._located(obs.x)  # raises naming a point outside Omega


# Learned posteriors touch process-global state: torch's default RNG (seeded per call inside
# `fork_rng`), the surrogate's train/eval mode, dropout switches and Pyro's global param store.
# Calls within one process are serialised by this lock, so a dask worker with several threads
# gives the same draws as a single-threaded one; parallelism comes from processes.
GLOBAL_STATE_LOCK = threading.RLock()


def replace_unconverged(
    source: np.ndarray, field: np.ndarray, converged: np.ndarray
) -> tuple[np.ndarray, np.ndarray, int]:
    """Never hand a non-converged forward solve to an acquisition as if it were a number.

    `source (S, n)`, `field (S, T, n)`, `converged (S, T)`. A field draw whose solve did not
    converge is replaced by a converged draw of the same source draw; a source draw none of
    whose field draws converged is replaced, with its fields, by a fully usable source draw.
    Returns the cleaned arrays and the number of replaced field draws; raises `SolverError`
    when no solve converged at all.
    """
    from ..errors import SolverError

    converged = np.asarray(converged, dtype=bool)
    if converged.all():
        return source, field, 0
    if not converged.any():
        raise SolverError(f"none of the {converged.size} forward solves of the posterior converged")
    source, field = source.copy(), field.copy()
    usable = np.flatnonzero(converged.any(1))
    for s in range(len(source)):
        if not converged[s].any():
            donor = usable[s % len(usable)]
            source[s], field[s] = source[donor], field[donor]
            continue
        ok = np.flatnonzero(converged[s])
        for j, t in enumerate(np.flatnonzero(~converged[s])):
            field[s, t] = field[s, ok[j % len(ok)]]
    return source, field, int((~converged).sum())


def _systematic(weights: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """`k` indices drawn by systematic resampling with probabilities `weights` (sum 1)."""
    edges = np.cumsum(weights)
    edges[-1] = 1.0
    return np.searchsorted(edges, (rng.random() + np.arange(k)) / k, side="right")


def condition_on_readings(
    samples: PosteriorSamples, nodes, rng: np.random.Generator
) -> PosteriorSamples:
    """Draws of `p(f, u | D, fantasised readings)`: readings at mesh `nodes` set to the
    predictive mean there ("kriging believer"), likelihood `N(y; u_st(node), sigma^2)`.

    Importance resampling, level by level, keeps the two-level shape `(S, T, n)`: source draws
    are resampled with weights `mean_t L_st`, then each kept source's field draws with weights
    `L_st`. The closed-form predictive (`exact`) is dropped, so acquisitions fall back to the
    sample estimators. With no nodes the samples are returned unchanged.
    """
    nodes = [int(j) for j in nodes]
    if not nodes:
        return samples
    F = samples.field  # (S, T, n)
    S, T, _ = F.shape
    at = F[:, :, nodes]  # (S, T, k)
    y = at.mean(axis=(0, 1))  # (k,)
    loglik = -0.5 * (((at - y) / samples.sigma) ** 2).sum(-1)  # (S, T)
    lik = np.exp(loglik - loglik.max())
    ws = lik.mean(1)
    s_idx = _systematic(ws / ws.sum(), S, rng)
    field = np.empty_like(F)
    for row, s in enumerate(s_idx):
        wt = lik[s] / lik[s].sum()
        field[row] = F[s, _systematic(wt, T, rng)]
    info = dict(samples.info)
    info["fantasised_nodes"] = tuple(nodes)
    return PosteriorSamples(samples.source[s_idx], field, samples.sigma, predictive=None, info=info)
