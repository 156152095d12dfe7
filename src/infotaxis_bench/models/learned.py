"""Common trunk of the learned surrogates: encoder + node decoder + source head.

`Context` bundles what the encoder produced for a batch of sensor sets: node features
`h (B, n, d)` and the pooled vector `zbar (B, d)`. Dropout modules are split in two groups so
that MC dropout can draw at two levels (paper, BALD): `source_modules` (encoder, node decoder,
source head) give the source draws f_s; `field_modules` (basis and flux heads for the CNWF,
the field head for the baseline) give the forward-model draws u_st.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from ..config import is_integer, is_number
from ..errors import UserInputError
from ..sensing import Observations, pad
from .fine import FineMesh
from .nn import Dropout, Encoder, NodeDecoder, mlp

# per-module dropout of the current architecture (arch 2): none in the encoder's attention,
# 0.05 at the source level (node features and source head: the source draws), 0.01 in the
# field-level heads (the forward-model draws BALD's second term needs). The reference
# Whitney-form code uses 0-0.01; a single 0.1 everywhere underfitted and blurred the source.
DROPOUT_RATES = {
    "encoder": 0.0,
    "decoder": 0.05,
    "source_head": 0.05,
    "basis_head": 0.01,
    "stream_head": 0.01,
    "edge_head": 0.01,
    "field_head": 0.01,
}
# multi-scale positional features (normalised coordinates, domain about [-1, 1]): the
# largest scale resolves a source of width 0.1 (shortest wavelength about 0.04 x the diameter)
FOURIER_SCALES = (1.0, 2.0, 4.0, 8.0)
# what a checkpoint written before `arch` existed was built with (arch 1)
LEGACY_CONFIG = {
    "arch": 1,
    "dropout_masks": "independent",
    "fourier_scales": None,
    "dropout_rates": {},
    "n_fourier": 32,
}
LEGACY_EXTRA = {"basis": "mlp", "flux_bound": "legacy"}


@dataclass
class SurrogateConfig:
    """The learned surrogates' architecture. `arch` 2 (the default) is the current design:
    multi-scale Fourier features, per-module dropout (`dropout_rates`, falling back to
    `dropout`), and for the CNWF the attention basis head and the sharp flux bound (its
    `extra`). Checkpoints written before `arch` existed load as arch 1 (`LEGACY_CONFIG`)."""

    d_model: int = 48
    heads: int = 4
    enc_depth: int = 2
    dec_depth: int = 1
    dropout: float = 0.05
    n_fourier: int = 64
    fourier_scale: float = 1.0
    d_scale: float = 1.0  # readings are divided by this (set from the training data)
    extra: dict = field(default_factory=dict)
    fourier_scales: list | None = field(default_factory=lambda: list(FOURIER_SCALES))
    dropout_rates: dict = field(default_factory=lambda: dict(DROPOUT_RATES))
    arch: int = 2
    # training-time dropout masks: "independent" (per node and feature, torch's default) or
    # "shared" (one mask per sample over the feature axis, the same at every node: channel
    # dropout, so the training noise is a smooth function perturbation, as MC-dropout draws are)
    dropout_masks: str = "shared"

    def __post_init__(self) -> None:
        for name, least in (("d_model", 1), ("heads", 1), ("enc_depth", 0), ("dec_depth", 0)):
            v = getattr(self, name)
            if not is_integer(v) or v < least:
                raise UserInputError(f"{name} must be an integer >= {least}, got {v!r}")
        if self.d_model % self.heads:
            raise UserInputError(
                f"d_model ({self.d_model}) must be a multiple of heads ({self.heads}): each "
                "attention head gets d_model / heads features"
            )
        if not is_integer(self.n_fourier) or self.n_fourier < 1:
            raise UserInputError(f"n_fourier must be a positive integer, got {self.n_fourier!r}")
        for name in ("fourier_scale", "d_scale"):
            v = getattr(self, name)
            if not (is_number(v) and np.isfinite(v) and v > 0):
                raise UserInputError(f"{name} must be a finite positive number, got {v!r}")
        if self.dropout_masks not in ("independent", "shared"):
            raise UserInputError(
                f"dropout_masks must be 'independent' or 'shared', got {self.dropout_masks!r}"
            )
        rates = {**{k: self.dropout for k in DROPOUT_RATES}, **dict(self.dropout_rates or {})}
        unknown = sorted(set(rates) - set(DROPOUT_RATES))
        if unknown:
            raise UserInputError(
                f"unknown module(s) {', '.join(map(repr, unknown))} in dropout_rates; "
                f"known: {', '.join(DROPOUT_RATES)}"
            )
        for k, v in [("dropout", self.dropout), *rates.items()]:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v < 1.0:
                raise UserInputError(f"dropout rate {k!r} must be a number in [0, 1), got {v!r}")
        if self.fourier_scales is not None:
            sc = list(self.fourier_scales)
            if not sc or any(
                isinstance(v, bool) or not isinstance(v, (int, float)) or v <= 0 for v in sc
            ):
                raise UserInputError(
                    f"fourier_scales must be a non-empty list of positive numbers, got {self.fourier_scales!r}"
                )
            if self.n_fourier < len(sc):
                raise UserInputError(
                    f"n_fourier ({self.n_fourier}) must be at least the number of fourier_scales ({len(sc)})"
                )

    def rate(self, module: str) -> float:
        """The dropout rate of one module (`dropout_rates`, else `dropout`)."""
        return float((self.dropout_rates or {}).get(module, self.dropout))

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Context:
    """Encoded sensor sets: node features `h (B0, n, d)` and pooled `zbar (B0, d)`.

    `rep`: each stored row stands for `rep` consecutive batch rows (batch size `B0 * rep`), so
    that T field draws per source context share one copy of `h`; the heads run their
    deterministic first layers once per stored row and expand at the first dropout."""

    h: torch.Tensor
    zbar: torch.Tensor
    rep: int = 1
    tok: torch.Tensor | None = None  # the encoder's tokens (B0, K, d), for heads that attend
    pad: torch.Tensor | None = None  # their padding mask (B0, K), True for padding

    def repeat(self, t: int) -> Context:
        """Each context repeated t times consecutively: (B,) -> (B*t,) (lazily)."""
        return Context(self.h, self.zbar, self.rep * t, self.tok, self.pad)

    @property
    def batch(self) -> int:
        return self.h.shape[0] * self.rep

    def expand(self, x: torch.Tensor) -> torch.Tensor:
        """Per-stored-row tensor `(B0, ...)` -> per-batch-row `(B0 * rep, ...)`."""
        return x if self.rep == 1 else x.repeat_interleave(self.rep, 0)

    @property
    def zbar_full(self) -> torch.Tensor:
        return self.expand(self.zbar)


class LearnedSurrogate(nn.Module):
    """A learned surrogate (the `Surrogate` contract of `models/base.py`, `learned = True`):
    `domain` the mesh geometry it serves, `checkpoint_path` the file its weights came from
    (None for a model built in memory; calibration files are tied to that file's content)."""

    name = ""
    has_forward_model = False
    learned = True

    def __init__(self, mesh: FineMesh, config: SurrogateConfig, domain=None) -> None:
        super().__init__()
        self.mesh = mesh
        self.config = config
        self.domain = domain
        self.checkpoint_path = None
        c = config
        scales = tuple(c.fourier_scales) if c.fourier_scales else None
        self.encoder = Encoder(
            c.d_model,
            c.heads,
            c.enc_depth,
            c.rate("encoder"),
            c.n_fourier,
            c.fourier_scale,
            c.d_scale,
            fourier_scales=scales,
        )
        self.decoder = NodeDecoder(
            c.d_model,
            c.heads,
            c.dec_depth,
            c.rate("decoder"),
            c.n_fourier,
            c.fourier_scale,
            fourier_scales=scales,
        )
        self.source_head = mlp(2 * c.d_model, c.d_model, 1, depth=3, dropout=c.rate("source_head"))

    def _set_dropout_masks(self) -> None:
        """Apply `config.dropout_masks` to every dropout (call at the end of `__init__`)."""
        shared = self.config.dropout_masks == "shared"
        for m in self.modules():
            if isinstance(m, Dropout):
                m.shared = shared

    @property
    def mesh_hash(self) -> str:
        return self.mesh.mesh_hash

    # ---- modules by dropout level ----------------------------------------------------------
    def source_modules(self) -> list[nn.Module]:
        return [self.encoder, self.decoder, self.source_head]

    def field_modules(self) -> list[nn.Module]:
        raise NotImplementedError

    # ---- encoding ---------------------------------------------------------------------------
    def tensors(self, obs: list[Observations]):
        x, d, m = pad(obs)
        dt = self.mesh.points.dtype
        return (
            self.mesh.normalise(torch.as_tensor(x, dtype=dt)),
            torch.as_tensor(d, dtype=dt),
            torch.as_tensor(m),
        )

    def context(self, x: torch.Tensor, d: torch.Tensor, mask: torch.Tensor) -> Context:
        """Encode sensor sets: `x (B, K, 2)` normalised coordinates, `d (B, K)`, `mask (B, K)`."""
        tok, zbar, padm = self.encoder(x, d, mask)
        h = self.decoder(self.mesh.nodes_normalised, tok, zbar, padm)
        return Context(h, zbar, 1, tok, padm)

    @staticmethod
    def _head(head: nn.Sequential, ctx: Context) -> torch.Tensor:
        """`head(cat[h, zbar])` without building the (B, n, 2d) concatenation: the first
        linear layer is split into its node part and its per-batch (zbar) part. The layers
        before the head's first dropout run once per stored context row (see `Context.rep`)."""
        first = head[0]
        d = ctx.h.shape[-1]
        y = nn.functional.linear(ctx.h, first.weight[:, :d])
        y = y + nn.functional.linear(ctx.zbar, first.weight[:, d:], first.bias)[:, None, :]
        cut = next((i for i, m in enumerate(head) if isinstance(m, Dropout)), len(head))
        for m in list(head)[1:cut]:
            y = m(y)
        y = ctx.expand(y)
        for m in list(head)[cut:]:
            y = m(y)
        return y

    def source(self, ctx: Context) -> torch.Tensor:
        """Source density `(B, n)`, non-negative with sum_i m_i f_i = 1."""
        raw = nn.functional.softplus(self._head(self.source_head, ctx)[..., 0]) + 1e-8
        return raw / (raw * self.mesh.weights).sum(-1, keepdim=True)

    def field_from_context(
        self, ctx: Context, f: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Predicted field `(B, n)` and convergence flags `(B,)` for sources `f (B, n)`."""
        raise NotImplementedError

    def forward(self, x, d, mask):
        ctx = self.context(x, d, mask)
        f = self.source(ctx)
        u, conv = self.field_from_context(ctx, f)
        return f, u, conv

    # ---- numpy conveniences -----------------------------------------------------------------
    @torch.no_grad()
    def predict(self, obs: Observations) -> dict[str, np.ndarray]:
        """Deterministic (dropout off) source and field estimates for one sensor set."""
        was = self.training
        self.eval()
        try:
            f, u, conv = self(*self.tensors([obs]))
        finally:
            self.train(was)
        return {
            "source": f[0].double().numpy(),
            "field": u[0].double().numpy(),
            "converged": bool(conv[0]),
        }
