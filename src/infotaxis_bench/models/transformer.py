"""Transformer baseline (the paper's Table I "Transformer (baseline)" row).

The same encoder and node decoder as the CNWF, with plain MLP heads for the source density f
and the field u, trained on the same data with the same losses, no PDE. It has no forward
model G(f): its field head does not take a source, so BALD (which needs u = G(f_s) for posterior
source draws) refuses it; `variance` and `random` work.
"""

from __future__ import annotations

import torch
from torch import nn

from .fine import FineMesh
from .learned import Context, LearnedSurrogate, SurrogateConfig
from .nn import mlp


class TransformerBaseline(LearnedSurrogate):
    name = "transformer"
    has_forward_model = False

    def __init__(self, mesh: FineMesh, config: SurrogateConfig, domain=None) -> None:
        super().__init__(mesh, config, domain)
        d = config.d_model
        self.field_head = mlp(2 * d, d, 1, depth=3, dropout=config.rate("field_head"))
        self._set_dropout_masks()

    def field_modules(self) -> list[nn.Module]:
        return [self.field_head]

    def field_from_context(self, ctx: Context, f: torch.Tensor | None = None):
        u = self._head(self.field_head, ctx)[..., 0] * self.config.d_scale
        u = u * (~self.mesh.boundary).to(u.dtype)  # the Dirichlet data is known: u = 0 there
        return u, torch.ones(u.shape[0], dtype=torch.bool, device=u.device)
