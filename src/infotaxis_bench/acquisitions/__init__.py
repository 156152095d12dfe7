"""Acquisitions: utilities on the mesh nodes from posterior samples, registered by name.

`bald` (paper eq. 1, Houlsby et al. 2011), `variance` (the paper's baseline), `random`;
`travel_cost` weighs any of them against the distance a robot drives to each site.
"""

from __future__ import annotations

from ..posteriors.base import Predictive
from .bald import BALD, BALDConfig, mixture_entropy, two_level_entropies
from .base import (
    ACQUISITIONS,
    ERR_NEEDS_FORWARD_MODEL,
    Acquisition,
    available_acquisitions,
    check_compatible,
    get_acquisition,
    register_acquisition,
)
from .random import Random
from .travel_cost import TravelCost, TravelCostConfig
from .variance import Variance, VarianceConfig

__all__ = [
    "ACQUISITIONS",
    "BALD",
    "ERR_NEEDS_FORWARD_MODEL",
    "Acquisition",
    "BALDConfig",
    "Predictive",
    "Random",
    "TravelCost",
    "TravelCostConfig",
    "Variance",
    "VarianceConfig",
    "available_acquisitions",
    "check_compatible",
    "get_acquisition",
    "mixture_entropy",
    "register_acquisition",
    "two_level_entropies",
]
