"""Conditional Neural Whitney Forms (CNWF): a learned, conservative coarse finite-element model.

Construction (Kinch et al. 2025, arXiv 2508.06981;
Shaffer et al., paper section "Structure Preserving Reduced Order Model"):

* Partition of unity: `W (B, P+1, n)`, rows 0..P-1 = softmax over P of node logits (zero on
  Dirichlet nodes), row P = indicator of the Dirichlet nodes (pinned coarse value 0). Columns
  sum to 1 at every fine node and W >= 0.
* Coarse operators from the fine ones, cell by cell: K_hat = W K W^T.
* Learned flux on the complete coarse graph, entering only through delta0^T (conservation by
  construction: 1^T delta0^T = 0):
    - advection: the Galerkin coarse action of a learned, exactly divergence-free velocity
      v = rot grad(psi) (psi a nodal stream function from a head), F_adv = delta0 A_adv u / (P+1).
      Because 1^T W C W^T u = 0 for interior u (C's columns of interior nodes sum to
      -int div v phi_j = 0), delta0^T F_adv = A_adv u exactly, and A_adv restricted to the
      interior coarse unknowns is skew-symmetric. (Choice: this contains the exact Galerkin
      coarse model of advection-diffusion when v is the true velocity; the edge-velocity MLP
      of the design note is the special case of a fixed coarse graph velocity.)
    - learned diffusion: F_diff = -a_e (u_j - u_i), a_e = softplus(...) >= 0;
    - nonlinear: F_nl = gamma * tanh(alpha_e s_e + beta_e d_e + c_e), |alpha|,|beta| <= 1, with
      gamma capped at `gamma_frac * lambda_min(eta K_hat_II) / Lip` so the residual stays
      strongly monotone (diffusion dominates the perturbation; unique solution).
* Residual on interior coarse rows: eta K_hat u - delta0^T F(u) - W M f = 0, u_B = 0;
  eta = 1/Pe. Solved by batched Newton (models/newton.py) with an IFT backward.
* Forward operator G(f) = W_I^T u*: `field_from_context(ctx, f)`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from .fine import FineMesh
from .learned import Context, LearnedSurrogate, SurrogateConfig
from .newton import NewtonOptions, incidence, lipschitz_bound, solve
from .nn import mlp


@dataclass
class CoarseOperator:
    W: torch.Tensor  # (B, P+1, n)
    L: torch.Tensor  # (B, P, P) linear part on interior coarse unknowns
    alpha: torch.Tensor  # (B, E)
    beta: torch.Tensor
    c: torch.Tensor
    gamma: torch.Tensor  # (B,)
    K_hat: torch.Tensor  # (B, P+1, P+1)
    A_adv: torch.Tensor  # (B, P+1, P+1)
    a_diff: torch.Tensor  # (B, E)
    stream: torch.Tensor | None = None  # (B, n) the stream function of the learned velocity

    def flux(self, u: torch.Tensor) -> torch.Tensor:
        """All edge fluxes `(B, E)` at interior coarse values `u (B, P)` (boundary value 0)."""
        P = u.shape[1]
        d0, avg = incidence(P + 1)
        d0, avg = d0.to(u), avg.to(u)
        uf = torch.cat([u, torch.zeros_like(u[:, :1])], 1)
        adv = (torch.einsum("bpq,bq->bp", self.A_adv, uf) @ d0.T) / (P + 1)
        diff = -self.a_diff * (uf @ d0.T)
        z = self.alpha * (uf @ avg.T) + self.beta * (uf @ d0.T) + self.c
        return -adv + diff + self.gamma[:, None] * torch.tanh(z)


class CNWF(LearnedSurrogate):
    name = "cnwf"
    has_forward_model = True

    def __init__(self, mesh: FineMesh, config: SurrogateConfig, domain=None) -> None:
        super().__init__(mesh, config, domain)
        c = config
        ex = {"n_coarse": 32, "eta": 0.1, "nonlinear": True, "gamma_frac": 0.5, "basis_depth": 2}
        ex.update(c.extra)
        c.extra = ex
        self.P = int(ex["n_coarse"])
        self.eta = float(ex["eta"])
        self.nonlinear = bool(ex["nonlinear"])
        self.gamma_frac = float(ex["gamma_frac"])
        d = c.d_model
        self.basis_head = mlp(2 * d, d, self.P, depth=int(ex["basis_depth"]), dropout=c.dropout)
        self.stream_head = mlp(2 * d, d, 1, depth=3, dropout=c.dropout)
        self.edge_head = mlp(2 * 3 + d, d, 4, depth=3, dropout=c.dropout)
        self.newton_options = NewtonOptions()
        self._set_dropout_masks()

    def field_modules(self) -> list[nn.Module]:
        return [self.basis_head, self.stream_head, self.edge_head]

    def basis(self, ctx: Context) -> torch.Tensor:
        """Partition of unity `W (B, P+1, n)`."""
        logits = self._head(self.basis_head, ctx)  # (B, n, P)
        w = torch.softmax(logits, dim=-1).transpose(1, 2)
        bnd = self.mesh.boundary.to(w.dtype)
        w = w * (1.0 - bnd)
        return torch.cat([w, bnd.expand(w.shape[0], 1, -1)], dim=1)

    def operator(self, ctx: Context) -> CoarseOperator:
        mesh, P = self.mesh, self.P
        W = self.basis(ctx)
        B = W.shape[0]
        K_hat = mesh.stiffness_coarse(W)
        psi = self._head(self.stream_head, ctx)[..., 0]
        A_adv = mesh.advection_coarse(W, psi)
        # coarse cell features: mass and centroid of each coarse function
        mu = torch.einsum("bpn,n->bp", W, mesh.weights).clamp_min(1e-12)
        cen = torch.einsum("bpn,n,nd->bpd", W, mesh.weights, mesh.nodes_normalised) / mu[..., None]
        i, j = torch.triu_indices(P + 1, P + 1, offset=1)
        feats = torch.cat(
            [
                cen[:, i],
                cen[:, j],
                torch.log(mu[:, i])[..., None],
                torch.log(mu[:, j])[..., None],
                ctx.zbar_full[:, None, :].expand(-1, len(i), -1),
            ],
            dim=-1,
        )
        e = self.edge_head(feats)  # (B, E, 4)
        a_diff = 0.01 * nn.functional.softplus(e[..., 0] - 2.0)
        d0, _ = incidence(P + 1)
        d0 = d0.to(W)
        D = torch.einsum("ep,be,eq->bpq", d0, a_diff, d0)
        L = (self.eta * K_hat + A_adv + D)[:, :P, :P]
        alpha, beta, c = torch.tanh(e[..., 1]), torch.tanh(e[..., 2]), e[..., 3]
        if self.nonlinear:
            with torch.no_grad():
                lam = torch.linalg.eigvalsh(self.eta * K_hat[:, :P, :P])[:, 0].clamp_min(0.0)
            gamma = self.gamma_frac * lam / lipschitz_bound(P + 1)
        else:
            gamma = torch.zeros(B, dtype=W.dtype)
        return CoarseOperator(W, L, alpha, beta, c, gamma, K_hat, A_adv, a_diff, psi)

    def load(self, op: CoarseOperator, f: torch.Tensor) -> torch.Tensor:
        """Coarse load W M f on the interior rows `(B, P)`."""
        return torch.einsum("bpn,bn->bp", op.W[:, : self.P], self.mesh.mass_apply(f))

    def solve_coarse(self, op: CoarseOperator, f: torch.Tensor):
        return solve(op.L, op.alpha, op.beta, op.c, op.gamma, self.load(op, f), self.newton_options)

    def field_from_context(self, ctx: Context, f: torch.Tensor):
        op = self.operator(ctx)
        u, conv = self.solve_coarse(op, f)
        return torch.einsum("bp,bpn->bn", u, op.W[:, : self.P]), conv

    def field_with_operator(self, op: CoarseOperator, f: torch.Tensor):
        """G(f) for a precomputed operator (several sources through one operator)."""
        u, conv = self.solve_coarse(op, f)
        return torch.einsum("bp,bpn->bn", u, op.W[:, : self.P]), conv
