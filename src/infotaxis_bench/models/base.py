"""Surrogate registry and contract: `load_surrogate(name, scenario)` returns a ready surrogate.

A surrogate is any object meeting the `Surrogate` protocol below; posteriors (see
`posteriors/`) rely on nothing else, and say in `Posterior.check` which surrogates they serve.
Learned surrogates (`learned = True`) are `torch.nn.Module`s (`models/learned.py`) that also
offer `context`, `source`, `field_from_context` and, with a forward model, `operator`; the
exact-physics reference needs no training.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

from ..errors import UserInputError
from ..registry import Registry

# name -> loader(scenario, **kwargs) -> surrogate
SURROGATES: Registry[Callable] = Registry("surrogate")


@runtime_checkable
class Surrogate(Protocol):
    """What every surrogate declares.

    `name` its registry name; `has_forward_model` whether it propagates a given source through
    a forward model G(f) (BALD and the refined posterior need one); `learned` whether it is a
    learned network (MC dropout, variational and refined posteriors need one); `mesh_hash` the
    content hash of the mesh it was built for; `domain` the geometry it serves.
    """

    name: str
    has_forward_model: bool
    learned: bool
    mesh_hash: str
    domain: Any


CONTRACT = ("name", "has_forward_model", "learned", "mesh_hash", "domain")


def check_surrogate(obj, name: str):
    """`obj` if it meets the `Surrogate` contract, else a `UserInputError` naming what it
    lacks (a plug-in loader that returns something else is caught where it is loaded)."""
    missing = [a for a in CONTRACT if not hasattr(obj, a)]
    if missing:
        raise UserInputError(
            f"surrogate {name!r} ({type(obj).__name__}) lacks {', '.join(missing)}: a surrogate "
            f"declares {', '.join(CONTRACT)} (see infotaxis_bench.models.base.Surrogate)"
        )
    return obj


def load_surrogate(name: str, scenario, **kwargs) -> Surrogate:
    return check_surrogate(SURROGATES.get(name)(scenario, **kwargs), name)
