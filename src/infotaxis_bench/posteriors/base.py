"""The posterior contract: `(surrogate, observations) -> PosteriorSamples`.

Acquisitions see only `PosteriorSamples`, never a model's internals (BoTorch's
model/posterior split). Two-level draws: `source[s]` is the s-th source draw, `field[s, t]`
the t-th forward-model draw for that source (BALD's second term needs the grouping).
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from ..registry import Registry
from ..sensing import Observations


@dataclass
class PosteriorSamples:
    """`source (S, n)` source draws, `field (S, T, n)` field draws; `sigma` the sensor noise.

    `exact` optionally carries a closed-form predictive (for the exact reference posterior);
    `info` carries diagnostics (e.g. Newton convergence flags `converged (S, T)`).
    """

    source: np.ndarray
    field: np.ndarray
    sigma: float
    exact: object | None = None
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


class Posterior(ABC):
    """Draws `PosteriorSamples` for a surrogate conditioned on observations."""

    name: str = ""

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
