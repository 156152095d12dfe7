"""Physics-refined posterior: MC-dropout source draws corrected through the surrogate's own
forward model G_theta (CNWF only; the transformer baseline has no forward model).

The amortised inverse S_theta(E_theta(D)) reads the readings through an encoder trained on
other instances; it does not check its source against them. This posterior does: each source
draw f_s (MC dropout at the source level, as `mc_dropout`) is moved to the MAP of

    sum_k (d_k - G(f)(x_k))^2 / (2 s^2)  +  strength * KL(f || f_s)

over densities f = exp(l) / sum_i m_i exp(l_i) (log-density l on the fine nodes, Adam from
l = log f_s, `steps` steps of size `lr`). G is the CNWF solve with the draw's context and the
field heads deterministic (dropout off), so the gradient passes through the Newton solve by
the implicit-function backward. `s^2 = sigma^2 + tau^2`, tau the model-discrepancy noise of
the surrogate's calibration (`calibration="auto"`: the file `infotaxis-bench calibrate`
wrote for the checkpoint; a dict `{"discrepancy": tau, ...}`; or `None`: sensor noise only,
which over-fits the readings with the forward model's error). The KL term keeps f near the
amortised draw where the readings say nothing (G sees f only through its P coarse loads).
Then T field draws per refined source use the field-head dropout masks, as in `mc_dropout`,
and the calibration (fitted for plain MC dropout) is applied to the predictive.

A refinement whose last solve did not converge keeps its unrefined draw; the count is in
`info["unrefined_draws"]`. Defaults (strength 30, 50 steps, lr 0.05) were chosen on validation
instances (seed 1) of the circle (reports/benchmarks.md, "Physics-refined posterior").
Measured (reports/benchmarks.md): on the circle, whose CNWF has a forward error of about 0.2,
it cuts the posterior-mean W2² by 11-23 % at m >= 20 (still above the transformer's) and
lets BALD beat random placement; on the hallway (forward error about 0.4) it does not help and
at m = 100 it hurt (+30 %): trust it only where the forward model's error given the true
source is small.
Cost: `steps` batched coarse solves with backward for the S draws, on top of `mc_dropout`.
This is semi-amortised inference (an amortised guess refined per instance, Kim et al. 2018,
"Semi-Amortized Variational Autoencoders"); it is not the paper's method, which uses S_theta
as is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..errors import UserInputError
from ..sensing import Observations
from .base import POSTERIORS
from .calibration import resolve
from .mc_dropout import MCDropoutConfig, MCDropoutPosterior

MAX_STEPS = 100_000  # MAP refinement steps per evaluation (the default is 50)


@dataclass(frozen=True)
class RefinedConfig(MCDropoutConfig):
    """`strength` of the misfit term, `steps` and `lr` of the MAP refinement; `calibration`
    and `masks` as for MC dropout (calibration "auto" by default)."""

    calibration: object = "auto"
    strength: float = 30.0
    steps: int = 50
    lr: float = 0.05

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (self.strength > 0 and self.steps >= 0 and self.lr > 0):
            raise UserInputError(
                f"refined needs strength > 0, steps >= 0, lr > 0; got {self.strength}, "
                f"{self.steps}, {self.lr}"
            )
        if self.steps > MAX_STEPS:
            raise UserInputError(
                f"refined steps must be at most {MAX_STEPS:,}, got {self.steps:,} (each is a "
                "pass of the refinement, per posterior evaluation)"
            )


@POSTERIORS.register("refined")
class RefinedPosterior(MCDropoutPosterior):
    name = "refined"
    Config = RefinedConfig

    def __init__(self, config=None, **options) -> None:
        super().__init__(config, **options)
        c = self.config
        self.strength, self.steps, self.lr = float(c.strength), int(c.steps), float(c.lr)

    def check(self, surrogate) -> None:
        super().check(surrogate)
        _require_forward_model(surrogate)

    def _noise_var(self, surrogate, obs: Observations) -> float:
        cal = resolve(self.calibration, surrogate)
        tau = 0.0 if cal is None else cal.at(len(obs)).discrepancy
        return obs.sigma**2 + tau**2

    def _adjust_sources(self, surrogate, ctx, f: torch.Tensor, obs: Observations):
        _require_forward_model(surrogate)  # the rest of `check` runs in `sample`
        if len(obs) == 0 or self.steps == 0:
            return f, {"unrefined_draws": 0}
        from ..models.pyro_model import _interp_weights

        s2 = self._noise_var(surrogate, obs)
        nodes, bary = _interp_weights(surrogate.domain, obs.x)
        d = torch.tensor(np.array(obs.d), dtype=f.dtype)  # obs arrays are read-only
        fields = surrogate.field_modules()
        for mod in fields:
            mod.eval()  # the refinement's forward model: field heads deterministic
        try:
            op = surrogate.operator(ctx)
            f_new, conv = refine_sources(
                surrogate, op, f, nodes, bary.to(f.dtype), d, s2, self.strength, self.steps, self.lr
            )
        finally:
            for mod in fields:
                mod.train()
        f_out = torch.where(conv[:, None], f_new, f)
        return f_out, {"unrefined_draws": int((~conv).sum())}


def _require_forward_model(surrogate) -> None:
    if not getattr(surrogate, "has_forward_model", False):
        raise UserInputError(
            f"posterior 'refined' corrects sources through the surrogate's forward model; "
            f"{getattr(surrogate, 'name', surrogate)!r} has none (use cnwf, or mc_dropout)"
        )


def _density(logits: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """exp(logits) normalised to a density: sum_i w_i f_i = 1."""
    e = torch.exp(logits - logits.max(-1, keepdim=True).values)
    return e / (e * w).sum(-1, keepdim=True)


def refine_sources(surrogate, op, f0, nodes, bary, d, s2, strength, steps, lr):
    """MAP refinement of source densities `f0 (B, n)` through `surrogate.field_with_operator`
    (see the module docstring); `nodes, bary (k, 3)` locate the readings `d (k,)`. Returns the
    refined densities and the convergence flags `(B,)` of the last solve."""
    w = surrogate.mesh.weights.to(f0.dtype)
    # f0 > 0 (softplus + 1e-8), and Adam moves each log-density by at most about lr per step,
    # so exp(logits - max) stays far above float32 underflow and log(f) is finite
    log_f0 = torch.log(f0)
    with torch.enable_grad():
        logits = log_f0.clone().requires_grad_(True)
        opt = torch.optim.Adam([logits], lr=lr)
        conv = torch.ones(f0.shape[0], dtype=torch.bool)
        for _ in range(steps):
            f = _density(logits, w)
            u, conv = surrogate.field_with_operator(op, f)
            ux = (u[:, nodes] * bary).sum(-1)
            misfit = ((ux - d) ** 2).sum(-1) / (2.0 * s2)
            kl = (w * f * (torch.log(f) - log_f0)).sum(-1)
            loss = (misfit + strength * kl).sum()
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        f = _density(logits, w)
        _, conv_last = surrogate.field_with_operator(op, f)
    return f.detach(), conv & conv_last
