"""Neural building blocks shared by the CNWF and the transformer baseline.

* `FourierFeatures`: fixed random Fourier features of coordinates (no learned order).
* `Encoder`: permutation-invariant self-attention over sensor tokens `(x_k, d_k)` with a
  padding mask; pre-norm blocks with dropout in every block; output tokens `Z (B, K, d)` and a
  masked-mean pooled vector `zbar (B, d)`. No positional/order encoding, so permuting tokens
  permutes `Z` and leaves `zbar` unchanged; padded tokens never influence real ones.
* `NodeDecoder`: every mesh node queries `Z` by cross-attention from an embedding of its
  coordinates -> node features `h (B, n, d)`.
* `Dropout`: inverted dropout with an optional *shared* mode for MC-dropout prediction: one
  mask per batch element over the feature axis, the same at every node/token, so that each
  batch element is one thinned network evaluated everywhere (a function draw, as in Gal &
  Ghahramani 2016) rather than independent noise per node. Models set it for training with
  `SurrogateConfig.dropout_masks` (channel dropout, the trainer's default for new models).
"""

from __future__ import annotations

import math
from contextlib import contextmanager

import torch
from torch import nn


class Dropout(nn.Module):
    """`nn.Dropout` with a `shared` switch (see the module docstring); no parameters, so
    checkpoints of models built with `nn.Dropout` load unchanged."""

    def __init__(self, p: float = 0.0) -> None:
        super().__init__()
        if not 0.0 <= p < 1.0:
            raise ValueError(f"dropout probability must be in [0, 1), got {p}")
        self.p = float(p)
        self.shared = False

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training or self.p == 0.0:
            return x
        if not self.shared:
            return nn.functional.dropout(x, self.p, True)
        shape = (x.shape[0],) + (1,) * (x.dim() - 2) + (x.shape[-1],)
        keep = torch.empty(shape, dtype=x.dtype, device=x.device).bernoulli_(1.0 - self.p)
        return x * (keep / (1.0 - self.p))

    def extra_repr(self) -> str:
        return f"p={self.p}, shared={self.shared}"


@contextmanager
def shared_dropout(module: nn.Module, shared: bool = True):
    """Within the block, every `Dropout` under `module` draws one mask per batch element."""
    drops = [m for m in module.modules() if isinstance(m, Dropout)]
    before = [m.shared for m in drops]
    for m in drops:
        m.shared = shared
    try:
        yield
    finally:
        for m, b in zip(drops, before, strict=True):
            m.shared = b


class FourierFeatures(nn.Module):
    """x (..., 2) -> [sin(2 pi x B), cos(2 pi x B), x] (..., 2F + 2), B fixed ~ N(0, scale^2).

    `scales` (multi-scale features): the F columns of B are split evenly over the scales, the
    columns of group k drawn from N(0, scales[k]^2), so one set of features resolves both the
    domain (scale ~1 in normalised coordinates) and a source's width (the shortest wavelength
    is about 1 / (3 max(scales)))."""

    def __init__(
        self,
        n_features: int = 32,
        scale: float = 1.0,
        seed: int = 0,
        scales: tuple[float, ...] | list[float] | None = None,
    ) -> None:
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        if not scales:
            B = torch.randn(2, n_features, generator=g) * scale
        else:
            if n_features < len(scales):
                raise ValueError(
                    f"{n_features} Fourier features cannot be split over {len(scales)} scales"
                )
            counts = [n_features // len(scales)] * len(scales)
            counts[-1] += n_features - sum(counts)
            B = torch.cat(
                [
                    torch.randn(2, k, generator=g) * float(s)
                    for k, s in zip(counts, scales, strict=True)
                ],
                dim=1,
            )
        self.register_buffer("B", B)
        self.out_dim = 2 * n_features + 2

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        proj = 2 * math.pi * x @ self.B
        return torch.cat([torch.sin(proj), torch.cos(proj), x], dim=-1)


def mlp(
    d_in: int, d_hidden: int, d_out: int, depth: int = 2, dropout: float = 0.0
) -> nn.Sequential:
    layers: list[nn.Module] = []
    d = d_in
    for _ in range(depth - 1):
        layers += [nn.Linear(d, d_hidden), nn.GELU(), Dropout(dropout)]
        d = d_hidden
    layers.append(nn.Linear(d, d_out))
    return nn.Sequential(*layers)


class Block(nn.Module):
    """Pre-norm attention block (self- or cross-attention) + MLP, dropout in both."""

    def __init__(self, d: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.norm_q = nn.LayerNorm(d)
        self.norm_kv = nn.LayerNorm(d)
        self.attn = nn.MultiheadAttention(d, heads, dropout=dropout, batch_first=True)
        self.norm_ff = nn.LayerNorm(d)
        self.ff = nn.Sequential(
            nn.Linear(d, 2 * d),
            nn.GELU(),
            Dropout(dropout),
            nn.Linear(2 * d, d),
            Dropout(dropout),
        )
        self.drop = Dropout(dropout)

    def forward(self, q: torch.Tensor, kv: torch.Tensor, pad: torch.Tensor | None) -> torch.Tensor:
        kvn = self.norm_kv(kv)
        a, _ = self.attn(self.norm_q(q), kvn, kvn, key_padding_mask=pad, need_weights=False)
        q = q + self.drop(a)
        return q + self.ff(self.norm_ff(q))


class Encoder(nn.Module):
    """Sensor set -> tokens `Z (B, K, d)` and pooled `zbar (B, d)`.

    Inputs: `x (B, K, 2)`, `d (B, K)` (readings divided by `d_scale`), `mask (B, K)` True for
    real tokens. A set with no real token gets a learned "no data" vector.
    """

    def __init__(
        self,
        d: int = 64,
        heads: int = 4,
        depth: int = 3,
        dropout: float = 0.1,
        n_fourier: int = 32,
        fourier_scale: float = 1.0,
        d_scale: float = 1.0,
        fourier_scales: tuple[float, ...] | None = None,
    ) -> None:
        super().__init__()
        self.ff = FourierFeatures(n_fourier, fourier_scale, seed=1, scales=fourier_scales)
        self.embed = mlp(self.ff.out_dim + 1, d, d, depth=2, dropout=dropout)
        self.blocks = nn.ModuleList(Block(d, heads, dropout) for _ in range(depth))
        self.norm = nn.LayerNorm(d)
        self.empty = nn.Parameter(torch.zeros(d))
        self.d_scale = d_scale

    def forward(self, x: torch.Tensor, d: torch.Tensor, mask: torch.Tensor):
        tok = self.embed(torch.cat([self.ff(x), (d / self.d_scale)[..., None]], dim=-1))
        pad = ~mask
        none = ~mask.any(dim=1)
        if none.any():  # attention over zero keys is undefined: give empty sets one dummy key
            pad = pad.clone()
            pad[none, 0] = False
        for blk in self.blocks:
            tok = blk(tok, tok, pad)
        tok = self.norm(tok)
        w = mask.to(tok.dtype)[..., None]
        zbar = (tok * w).sum(1) / w.sum(1).clamp_min(1.0)
        zbar = torch.where(none[:, None], self.empty.expand_as(zbar), zbar)
        return tok, zbar, pad


class NodeDecoder(nn.Module):
    """Node coordinates `(n, 2)` query the tokens -> node features `h (B, n, d)`."""

    def __init__(
        self,
        d: int = 64,
        heads: int = 4,
        depth: int = 2,
        dropout: float = 0.1,
        n_fourier: int = 32,
        fourier_scale: float = 1.0,
        fourier_scales: tuple[float, ...] | None = None,
    ) -> None:
        super().__init__()
        self.ff = FourierFeatures(n_fourier, fourier_scale, seed=2, scales=fourier_scales)
        self.embed = mlp(self.ff.out_dim, d, d, depth=2)
        # one dropout on the node features instead of one per block: per-node tensors are
        # large (B x n x d) and the random masks dominated the step time
        self.blocks = nn.ModuleList(Block(d, heads, 0.0) for _ in range(depth))
        self.mix = mlp(2 * d, d, d, depth=2)
        self.norm = nn.LayerNorm(d)
        self.drop = Dropout(dropout)

    def forward(
        self, nodes: torch.Tensor, tok: torch.Tensor, zbar: torch.Tensor, pad: torch.Tensor
    ):
        B = tok.shape[0]
        q = self.embed(self.ff(nodes)).expand(B, -1, -1)
        for blk in self.blocks:
            q = blk(q, tok, pad)
        h = self.mix(torch.cat([q, zbar[:, None, :].expand_as(q)], dim=-1))
        return self.drop(self.norm(h + q))
