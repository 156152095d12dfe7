"""Loaders of the learned surrogates, registered in `SURROGATES` as `cnwf` and `transformer`.

`load_surrogate("cnwf", scenario)` loads the shipped default checkpoint for the scenario
(`models/default/cnwf-circle.pt`, ...; see docs/models.md); pass `checkpoint=PATH` for another.
A checkpoint trained on another mesh is refused with a clear error.
"""

from __future__ import annotations

from ..errors import UserInputError
from .base import SURROGATES
from .checkpoint import default_checkpoint, load_checkpoint


def _loader(model_name: str):
    def load(scenario, checkpoint: str | None = None):
        path = checkpoint or default_checkpoint(model_name, scenario.name)
        if checkpoint is None and not path.exists():
            raise UserInputError(
                f"no shipped {model_name} model for scenario {scenario.name!r} ({path} missing); "
                f"train one with `infotaxis-bench train --model {model_name} --scenario {scenario.name}` "
                "and pass checkpoint=PATH, or use surrogate 'exact'"
            )
        model, _blob = load_checkpoint(path, scenario, expect=model_name)
        return model

    return load


SURROGATES.register("cnwf")(_loader("cnwf"))
SURROGATES.register("transformer")(_loader("transformer"))
