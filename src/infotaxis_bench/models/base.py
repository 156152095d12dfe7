"""Surrogate registry: `load_surrogate(name, scenario)` returns a ready surrogate.

A surrogate is any object with `name`, `has_forward_model` (can it propagate a given source
through a forward model G(f)?) and `mesh_hash`; posteriors (see `posteriors/`) know how to
draw from it. Learned surrogates are `torch.nn.Module`s wrapped for Pyro; the exact-physics
reference needs no training.
"""

from __future__ import annotations

from collections.abc import Callable

from ..registry import Registry

# name -> loader(scenario, **kwargs) -> surrogate
SURROGATES: Registry[Callable] = Registry("surrogate")


def load_surrogate(name: str, scenario, **kwargs):
    return SURROGATES.get(name)(scenario, **kwargs)
