"""Where the shipped learned models live (`models/default/*.pt`), without importing torch:
the trial hash asks for every arm's checkpoint, and an `exact` arm has none to load."""

from __future__ import annotations

from pathlib import Path

DEFAULT_DIR = Path(__file__).parent / "default"


def default_checkpoint(model: str, scenario_name: str) -> Path:
    """Where the shipped `model` for a scenario lives (built-ins only ship models; a scenario
    file's label names a path that does not exist, and the error says how to train one)."""
    from ..scenarios import scenario_label

    return DEFAULT_DIR / f"{model}-{scenario_label(scenario_name)}.pt"
