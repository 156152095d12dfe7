"""Offline training of the learned surrogates.

The names below are imported on first use (PEP 562), so `training.sampler`, which evaluation
and validation use on the exact path, imports without torch.
"""

from importlib import import_module

_WHERE = {
    "ObservationSampler": "sampler",
    "TrainConfig": "train",
    "Trainer": "train",
    "export_default": "train",
    "loss_terms": "losses",
    "rel_m_error": "losses",
}


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(import_module(f"{__name__}.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "ObservationSampler",
    "TrainConfig",
    "Trainer",
    "export_default",
    "loss_terms",
    "rel_m_error",
]
