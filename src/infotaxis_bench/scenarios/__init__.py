"""Built-in scenarios, registered by name: `circle`, `hallway`."""

from .base import SCENARIOS, Flow, Instance, Scenario
from .circle import Circle
from .hallway import Hallway
from .lookup import get_scenario, scenario_label

__all__ = [
    "SCENARIOS",
    "Circle",
    "Flow",
    "Hallway",
    "Instance",
    "Scenario",
    "get_scenario",
    "scenario_label",
]


def available_scenarios() -> list[str]:
    return SCENARIOS.names()
