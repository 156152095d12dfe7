"""Built-in scenarios, registered by name: `circle`, `hallway`."""

from .base import SCENARIOS, Flow, Instance, Scenario, get_scenario
from .circle import Circle
from .hallway import Hallway

__all__ = ["SCENARIOS", "Circle", "Flow", "Hallway", "Instance", "Scenario", "get_scenario"]


def available_scenarios() -> list[str]:
    return SCENARIOS.names()
