"""Offline training of the learned surrogates."""

from .sampler import ObservationSampler
from .train import TrainConfig, Trainer, export_default, loss_terms, rel_m_error

__all__ = [
    "ObservationSampler",
    "TrainConfig",
    "Trainer",
    "export_default",
    "loss_terms",
    "rel_m_error",
]
