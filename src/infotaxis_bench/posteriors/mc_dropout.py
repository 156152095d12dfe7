"""MC-dropout posterior (the paper's): dropout kept active at prediction time, two levels.

Masks of the encoder, node decoder and source head give the source draws f_s (S of them);
masks of the basis and flux heads (CNWF) or of the field head (transformer) give the field
draws u_st (T per source). Batched: the S contexts are drawn in one batch of S, and the field
heads run once on S*T copies, each with its own masks (Gal & Ghahramani 2016).

`masks="shared"` (default): each draw uses one dropout mask over the feature axis for all
mesh nodes and sensor tokens -- one thinned network evaluated everywhere, i.e. a *function*
draw, which is what the Bayesian reading of MC dropout means. `masks="independent"`: a fresh
mask per node and feature (what `model.train()` does, the training-time noise); its draws are
rough from node to node, and cost about 1.5x more to draw (random masks of size S*T x n x d).
Attention-weight dropout inside `nn.MultiheadAttention` stays per element in both modes.

`calibration` (off by default, the paper's method): `"auto"` applies the calibration fitted
for the surrogate's checkpoint by `infotaxis-bench calibrate` (field-spread inflation and a
model-discrepancy noise, see `posteriors.calibration`), a path names such a file, a dict
`{"inflation": a, "discrepancy": tau}` gives the numbers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..errors import UserInputError
from ..models.nn import shared_dropout
from ..sensing import Observations
from .base import (
    GLOBAL_STATE_LOCK,
    POSTERIORS,
    Posterior,
    PosteriorSamples,
    check_request,
    replace_unconverged,
)
from .calibration import resolve


def _check(surrogate) -> None:
    if not surrogate.learned:
        raise UserInputError(
            f"posterior needs a learned surrogate (cnwf, transformer); got {getattr(surrogate, 'name', surrogate)!r}"
        )


MASKS = ("shared", "independent")


@dataclass(frozen=True)
class MCDropoutConfig:
    """`masks` one dropout mask per draw shared by every node ("shared") or per node;
    `calibration` None, "auto" (the file next to the checkpoint), a file path, a dict
    `{"inflation", "discrepancy"}` or a `Calibration` (`posteriors/calibration.py`)."""

    masks: str = "shared"
    calibration: object = None

    def __post_init__(self) -> None:
        if self.masks not in MASKS:
            raise UserInputError(f"dropout masks must be one of {MASKS}, got {self.masks!r}")
        c = self.calibration
        if c is not None and not isinstance(c, str):
            resolve(c, None)  # a dict or Calibration is checked now, files at use


@POSTERIORS.register("mc_dropout")
class MCDropoutPosterior(Posterior):
    name = "mc_dropout"
    MASKS = MASKS
    Config = MCDropoutConfig

    def __init__(self, config=None, **options) -> None:
        super().__init__(config, **options)
        self.masks = self.config.masks
        self.calibration = self.config.calibration

    def check(self, surrogate) -> None:
        """Refuse, before a study runs, a surrogate this posterior cannot serve."""
        _check(surrogate)
        resolve(self.calibration, surrogate)

    def sample(
        self, surrogate, obs: Observations, n_source: int, n_field: int, rng: np.random.Generator
    ) -> PosteriorSamples:
        _check(surrogate)
        check_request(surrogate, obs, n_source, n_field)
        gen_seed = int(rng.integers(0, 2**62))
        with GLOBAL_STATE_LOCK:
            f, u, conv, extra = self._draw(surrogate, obs, n_source, n_field, gen_seed)
        n = f.shape[1]
        flags = conv.numpy().reshape(n_source, n_field)
        src, fld, replaced = replace_unconverged(
            f.double().numpy(), u.double().numpy().reshape(n_source, n_field, n), flags
        )
        ps = PosteriorSamples(
            src, fld, obs.sigma, info={"converged": flags, "replaced_draws": replaced, **extra}
        )
        cal = resolve(self.calibration, surrogate)
        return ps if cal is None else cal.at(len(obs)).apply(ps)

    def _adjust_sources(self, surrogate, ctx, f: torch.Tensor, obs: Observations):
        """Hook for subclasses: change the source draws `f (S, n)` before the field draws;
        returns `(f, info)`, `info` a dict merged into `PosteriorSamples.info`."""
        return f, {}

    def _draw(self, surrogate, obs: Observations, n_source: int, n_field: int, seed: int):
        was = surrogate.training
        surrogate.train()  # dropout on (there is no batch norm in these models)
        try:
            shared = shared_dropout(surrogate, self.masks == "shared")
            with torch.no_grad(), torch.random.fork_rng(devices=[]), shared:
                torch.manual_seed(seed)
                x, d, m = surrogate.tensors([obs])
                ctx = surrogate.context(
                    x.expand(n_source, -1, -1), d.expand(n_source, -1), m.expand(n_source, -1)
                )
                f, extra = self._adjust_sources(surrogate, ctx, surrogate.source(ctx), obs)
                u, conv = surrogate.field_from_context(
                    ctx.repeat(n_field), f.repeat_interleave(n_field, 0)
                )
        finally:
            surrogate.train(was)
        return f, u, conv, extra
