"""Offline training of the learned surrogates."""

from .losses import loss_terms, rel_m_error
from .sampler import ObservationSampler
from .train import TrainConfig, Trainer, export_default

__all__ = [
    "ObservationSampler",
    "TrainConfig",
    "Trainer",
    "export_default",
    "loss_terms",
    "rel_m_error",
]
