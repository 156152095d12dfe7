"""Controllers: explicit-state team policies (the paper's Algorithms 1 and 2), by name.

`global_waypoint` (greedy sites with an exclusion radius), `gradient_ascent` (information-
gradient ascent), `gossip` (distributed, per-robot histories fused with neighbours),
`nearest_first` (each robot to the nearest unvisited node by geodesic distance: a baseline).
"""

from __future__ import annotations

from .base import (
    CONTROLLERS,
    Controller,
    ControllerState,
    available_controllers,
    check_positions,
    get_controller,
    register_controller,
)
from .gossip import Gossip, GossipConfig, neighbours
from .gradient import GradientAscent, GradientConfig, safe_step, utility_gradient
from .nearest_first import NearestFirst, NearestFirstConfig
from .travel import TravelConfig
from .waypoint import GlobalWaypoint, WaypointConfig, greedy_sites

__all__ = [
    "CONTROLLERS",
    "Controller",
    "ControllerState",
    "GlobalWaypoint",
    "Gossip",
    "GossipConfig",
    "GradientAscent",
    "GradientConfig",
    "NearestFirst",
    "NearestFirstConfig",
    "TravelConfig",
    "WaypointConfig",
    "available_controllers",
    "check_positions",
    "get_controller",
    "greedy_sites",
    "neighbours",
    "register_controller",
    "safe_step",
    "utility_gradient",
]
