"""The acquisition contract: `PosteriorSamples -> utility U on the mesh nodes (n,)`.

An acquisition sees only the posterior samples (BoTorch's model/posterior split), never a
model's internals. Each one declares whether it needs a forward model `G(f)` (BALD, paper
eq. 1, does: its second term needs field draws grouped by source draw) and has its own
dataclass config, validated on construction. Acquisitions are registered by name with
`@register_acquisition(name)` and built with `get_acquisition(name, **config)`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from ..config import Configurable, NoConfig, build_config  # noqa: F401  (re-exported)
from ..errors import UserInputError
from ..posteriors.base import PosteriorSamples
from ..registry import Registry

ERR_NEEDS_FORWARD_MODEL = (
    "acquisition {acq!r} needs a forward model G(f); surrogate {sur!r} has none — use {alts}, "
    "or a surrogate with a forward model"
)


def check_positive(what: str, v: Any) -> None:
    if not (isinstance(v, int | float | np.number) and np.isfinite(v) and v > 0):
        raise UserInputError(f"{what} must be a positive finite number, got {v!r}")


class Acquisition(Configurable, ABC):
    """Maps `PosteriorSamples` to a utility `(n,)` on the mesh nodes (larger = sample there).

    Subclasses set `name`, `needs_forward_model`, `Config` (a dataclass) and implement
    `utility`; `__call__` validates the input and the output. One that needs the mesh the
    utility lives on (node coordinates, lumped weights: e.g. a transport distance between
    source draws) sets `needs_domain` and reads `self.domain`, which the study binds once
    per arm (`bind(domain)`) before any call.
    """

    kind: ClassVar[str] = "acquisition"
    needs_forward_model: ClassVar[bool] = False
    #: a wrapper over another acquisition (its needs are those of what it wraps): never
    #: offered as an alternative to one that needs a forward model
    wraps_another: ClassVar[bool] = False
    needs_domain: ClassVar[bool] = False
    domain: Any = None

    def bind(self, domain) -> Acquisition:
        """Give the acquisition the mesh of the samples' nodes (`geometry.Domain`); returns self."""
        self.domain = domain
        return self

    def __call__(self, samples: PosteriorSamples, rng: np.random.Generator) -> np.ndarray:
        """Utility `(n,)` from samples with `field (S, T, n)`; `rng` for randomised ones."""
        if not isinstance(samples, PosteriorSamples):
            raise UserInputError(
                f"acquisition {self.name!r} expects PosteriorSamples, got {type(samples).__name__}"
            )
        if not np.all(np.isfinite(samples.field)):
            raise UserInputError(
                "posterior field draws contain NaN or infinite values; check the surrogate's "
                "solve (PosteriorSamples.info may carry convergence flags)"
            )
        if not samples.sigma > 0:
            raise UserInputError(f"sensor noise sigma must be positive, got {samples.sigma}")
        if self.needs_domain and getattr(self.domain, "n", None) != samples.field.shape[-1]:
            raise UserInputError(
                f"acquisition {self.name!r} needs the mesh of the draws' "
                f"{samples.field.shape[-1]} nodes, got "
                + ("none" if self.domain is None else f"one of {self.domain.n} nodes")
                + ": call bind(domain) first (a study does it for every arm)"
            )
        u = np.asarray(self.utility(samples, rng), dtype=float)
        n = samples.field.shape[-1]
        if u.shape != (n,) or not np.all(np.isfinite(u)):  # pragma: no cover - a bug if hit
            raise RuntimeError(f"acquisition {self.name!r} returned a bad utility {u.shape}")
        return u

    @abstractmethod
    def utility(self, samples: PosteriorSamples, rng: np.random.Generator) -> np.ndarray: ...

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.config})"


ACQUISITIONS: Registry[type[Acquisition]] = Registry("acquisition")


#: class decorator: register an `Acquisition` subclass under a name (sets `cls.name`)
register_acquisition = ACQUISITIONS.register_named


def get_acquisition(name: str, **config) -> Acquisition:
    """Build a registered acquisition; unknown names and options list the known ones."""
    return ACQUISITIONS.get(name)(**config)


def available_acquisitions() -> list[str]:
    return ACQUISITIONS.names()


def check_compatible(acquisition: Acquisition | type[Acquisition] | str, surrogate) -> None:
    """Raise `UserInputError` if the acquisition needs a forward model the surrogate lacks."""
    cls = ACQUISITIONS.get(acquisition) if isinstance(acquisition, str) else acquisition
    if cls.needs_forward_model and not getattr(surrogate, "has_forward_model", False):
        alts = [
            n
            for n in ACQUISITIONS.names()
            if not (ACQUISITIONS.get(n).needs_forward_model or ACQUISITIONS.get(n).wraps_another)
        ]
        alts.sort(key=lambda n: (n != "variance", n))  # the paper's baseline first
        raise UserInputError(
            ERR_NEEDS_FORWARD_MODEL.format(
                acq=cls.name,
                sur=getattr(surrogate, "name", type(surrogate).__name__),
                alts=" or ".join(repr(a) for a in alts) or "another acquisition",
            )
        )
