"""Finding a scenario: `get_scenario(name or path)` and `scenario_label`.

Above both `base` (the registry of the built-ins) and `user` (scenario files), between which
it chooses; the package's `__init__` is its public face (`from infotaxis_bench.scenarios
import get_scenario, scenario_label`).
"""

from __future__ import annotations

from .base import SCENARIOS, Scenario
from .user import is_scenario_file, load_user_scenario, read_spec


def scenario_label(name) -> str:
    """A short name for file names and messages: a built-in's name, or a scenario file's label
    (its `name`, by default its stem: `examples/lab/lab.toml` -> `lab`); the content hash, not
    this label, tells files apart."""
    return read_spec(name).label if is_scenario_file(name) else str(name)


def get_scenario(name: str, **kwargs) -> Scenario:
    """Instantiate a registered scenario by name (unknown names list the known ones), or a
    user's scenario from a file path ending in `.toml`, `.geo` or `.msh` (`scenarios/user.py`)."""
    if is_scenario_file(name):
        return load_user_scenario(name, **kwargs)
    return SCENARIOS.get(name)(**kwargs)
