"""Conditional Neural Whitney Forms (CNWF): a learned, conservative coarse finite-element model.

Construction (Kinch et al. 2025, arXiv 2508.06981;
Shaffer et al., paper section "Structure Preserving Reduced Order Model"):

* Partition of unity: `W (B, P+1, n)`, rows 0..P-1 = softmax over P of node logits (zero on
  Dirichlet nodes), row P = indicator of the Dirichlet nodes (pinned coarse value 0). Columns
  sum to 1 at every fine node and W >= 0. Two basis heads (`extra["basis"]`):
    - "attention" (arch 2, the default): P coarse functions, each with a learned centre c_p
      (initialised by weighted k-means of the interior nodes) and width w_p, and its own query
      q_p that attends to the readings' tokens (two cross-attention blocks). Per reading set the
      query moves its centre (c_p + 0.5 tanh(.), normalised units) and scales its width
      (w_p e^{tanh(.)}), so the coarse space follows the plume like an adaptive mesh. Logits
      l_np = -|x_n - c_p(z)|^2 / (2 w_p(z)^2) + <k_n, q_p> / sqrt(d), with k_n from the node
      features. The geometric term makes the initial basis a soft Voronoi partition of full
      rank; the moves and the attention term adapt it without a pooled bottleneck.
    - "mlp" (arch 1): logits = MLP([h_n, zbar]), which collapsed to an effective rank of 7-13
      of 32 in the arch-1 models (reports/benchmarks.md).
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
    - nonlinear: F_nl = gamma * tanh(alpha_e s_e + beta_e d_e + c_e). Two bounds
      (`extra["flux_bound"]`):
        - "sharp" (arch 2): alpha in (-1, 1), beta in (-1, 0). The beta part then adds a
          positive semi-definite (diffusive) term to the Jacobian's symmetric part and needs no
          bound; only the alpha part does: gamma = gamma_frac * lambda_min(sym(L_II)) /
          (||delta0|| ||Avg||), with L the whole linear part (eta K_hat + learned diffusion; the
          advection is skew). Then sym(J) >= (1 - gamma_frac) lambda_min(sym(L_II)) > 0.
        - "legacy" (arch 1): |alpha|, |beta| <= 1 and gamma = gamma_frac * lambda_min(eta
          K_hat_II) / (||delta0|| (||delta0|| + ||Avg||)), which a collapsed basis rounded to
          about 1e-8.
        - "scaled": the sharp bound's alpha and beta, and a strength per edge, gamma_e =
          gamma_frac * lambda_min(D^-1/2 sym(L_II) D^-1/2) * min(d_i, d_j) / P with
          d = diag(sym(L_II)) (an edge to the boundary function takes its interior end's d).
          The sharp gamma takes lambda_min of the unnormalised operator, which coarse
          functions of very different mass (an adaptive basis) drive towards 0; the
          Jacobi-scaled lambda_min is invariant to rescaling the functions. Monotone because
          sym(J) is congruent to D^-1/2 sym(J) D^-1/2, whose nonlinear part has norm at most
          ||X|| ||Y|| with X = diag(sqrt(gamma_e)) delta0 D^-1/2 and Y likewise with Avg,
          matrices whose entries are at most sqrt(gamma~) (and half that), with two entries per
          row and P per column: ||X|| ||Y|| <= gamma~ P.
      Either way the residual stays strongly monotone (unique solution, Newton well posed).
* Residual on interior coarse rows: eta K_hat u - delta0^T F(u) - W M f = 0, u_B = 0;
  eta = 1/Pe. Solved by batched Newton (models/newton.py) with an IFT backward.
* Forward operator G(f) = W_I^T u*: `field_from_context(ctx, f)`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ..errors import UserInputError
from .fine import FineMesh
from .learned import Context, LearnedSurrogate, SurrogateConfig
from .newton import (
    NewtonOptions,
    alpha_lipschitz_bound,
    edge_avg,
    edge_diff,
    edges,
    graph_laplacian,
    lipschitz_bound,
    solve,
)
from .nn import Block, FourierFeatures, mlp

BASIS_HEADS = ("attention", "mlp")
FLUX_BOUNDS = ("sharp", "legacy", "scaled")


def kmeans_centres(points: np.ndarray, weights: np.ndarray, k: int, iters: int = 50) -> np.ndarray:
    """Weighted k-means (Lloyd, deterministic farthest-point start) of `points (n, 2)` -> `(k, 2)`."""
    if len(points) < k:
        raise UserInputError(
            f"the CNWF needs at least n_coarse = {k} interior mesh nodes, the mesh has {len(points)}"
        )
    c0 = np.average(points, axis=0, weights=weights)
    idx = [int(np.argmin(((points - c0) ** 2).sum(1)))]
    dist = ((points - points[idx[0]]) ** 2).sum(1)
    for _ in range(k - 1):
        idx.append(int(np.argmax(dist)))
        dist = np.minimum(dist, ((points - points[idx[-1]]) ** 2).sum(1))
    c = points[idx].copy()
    for _ in range(iters):
        lab = np.argmin(((points[:, None] - c[None]) ** 2).sum(-1), axis=1)
        new = c.copy()
        for j in range(k):
            sel = lab == j
            if sel.any():
                new[j] = np.average(points[sel], axis=0, weights=weights[sel])
        if np.allclose(new, c):
            break
        c = new
    return c


class AttentionBasis(nn.Module):
    """The arch-2 basis head (see the module docstring): logits `(B, n, P)`."""

    def __init__(
        self, mesh: FineMesh, P: int, d: int, heads: int, dropout: float, ff, moves: bool = True
    ) -> None:
        super().__init__()
        nodes = mesh.nodes_normalised.double().numpy()
        interior = ~mesh.boundary.numpy()
        w = mesh.weights.double().numpy()
        c = kmeans_centres(nodes[interior], w[interior], P)
        area = float(w[interior].sum()) / mesh.length_scale**2  # in normalised units
        width = 0.5 * np.sqrt(area / P)  # half the typical cell spacing
        self.centre = nn.Parameter(torch.as_tensor(c, dtype=torch.float32))
        self.log_width = nn.Parameter(torch.full((P,), float(np.log(width))))
        self.ff = ff
        self.query_embed = mlp(ff.out_dim, d, d, depth=2)
        self.blocks = nn.ModuleList(Block(d, heads, 0.0) for _ in range(2))
        self.query_out = mlp(d, 2 * d, d, depth=2, dropout=dropout)
        self.key = mlp(2 * d, 2 * d, d, depth=2, dropout=dropout)
        # per reading set, each function's centre moves (up to MOVE normalised units) and its
        # width scales (by up to e^{+-1}): the coarse space follows the plume like an adaptive
        # mesh, while distinct centres keep it at full rank
        self.move = mlp(d, d, 3, depth=2, dropout=dropout) if moves else None
        # the attention terms start at zero moves and small logits: the initial basis is the
        # soft Voronoi partition of the k-means centres
        for head in (self.key, self.query_out):
            nn.init.normal_(head[-1].weight, std=0.1 / np.sqrt(head[-1].in_features))
            nn.init.zeros_(head[-1].bias)
        if self.move is not None:
            nn.init.zeros_(self.move[-1].weight)
            nn.init.zeros_(self.move[-1].bias)

    MOVE = 0.5

    def forward(self, model: LearnedSurrogate, ctx: Context) -> torch.Tensor:
        if ctx.tok is None:
            raise ValueError("the attention basis head needs the encoder's tokens in the context")
        x = model.mesh.nodes_normalised.to(self.centre)
        q = self._queries(ctx)
        if self.move is None:  # static centres (ablation)
            centre, log_w = self.centre[None], self.log_width[None]
        else:
            mv = self.move(q)  # (B, P, 3)
            centre = self.centre[None] + self.MOVE * torch.tanh(mv[..., :2])
            log_w = self.log_width[None] + torch.tanh(mv[..., 2])
        geo = -((x[None, :, None, :] - centre[:, None]) ** 2).sum(-1) / (
            2 * torch.exp(2 * log_w)[:, None, :]
        )  # (B, n, P)
        qo = self.query_out(q)
        k = model._head(self.key, ctx)  # (B, n, d)
        att = torch.einsum("bnd,bpd->bnp", k, qo) / np.sqrt(qo.shape[-1])
        return geo + att

    def _queries(self, ctx: Context) -> torch.Tensor:
        """Each coarse function's query after attending to the readings `(B, P, d)`."""
        q = self.query_embed(self.ff(self.centre)).expand(ctx.tok.shape[0], -1, -1)
        for blk in self.blocks:
            q = blk(q, ctx.tok, ctx.pad)
        return ctx.expand(q)

    @torch.no_grad()
    def centres(self, ctx: Context) -> torch.Tensor:
        """The coarse functions' centres `(B, P, 2)` for encoded readings (normalised units)."""
        if self.move is None:
            return self.centre[None].expand(ctx.batch, -1, -1)
        return self.centre[None] + self.MOVE * torch.tanh(self.move(self._queries(ctx))[..., :2])


def scaled_flux_strength(sym: torch.Tensor, i: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
    """Per-edge strengths `(B, E)` of the "scaled" flux bound before `gamma_frac`: lambda_min
    of the Jacobi-scaled symmetric linear part `sym (B, P, P)` times min(d_i, d_j) / P
    (the module docstring). Invariant to a diagonal rescaling S sym S up to the edges'
    min(d_i, d_j), which scale with the functions."""
    P = sym.shape[-1]
    d = torch.diagonal(sym, dim1=1, dim2=2).clamp_min(torch.finfo(sym.dtype).tiny)
    r = d.rsqrt()
    lam = torch.linalg.eigvalsh(sym * r[:, :, None] * r[:, None, :])[:, 0].clamp_min(0.0)
    dd = torch.cat([d, torch.full_like(d[:, :1], float("inf"))], 1)  # the boundary function
    return lam[:, None] * torch.minimum(dd[:, i], dd[:, j]) / P


@dataclass
class CoarseOperator:
    W: torch.Tensor  # (B, P+1, n)
    L: torch.Tensor  # (B, P, P) linear part on interior coarse unknowns
    alpha: torch.Tensor  # (B, E)
    beta: torch.Tensor
    c: torch.Tensor
    gamma: torch.Tensor  # (B,), or (B, E) per edge with the "scaled" bound
    K_hat: torch.Tensor  # (B, P+1, P+1)
    A_adv: torch.Tensor  # (B, P+1, P+1)
    a_diff: torch.Tensor  # (B, E)
    stream: torch.Tensor | None = None  # (B, n) the stream function of the learned velocity

    def flux(self, u: torch.Tensor) -> torch.Tensor:
        """All edge fluxes `(B, E)` at interior coarse values `u (B, P)` (boundary value 0)."""
        P = u.shape[1]
        i, j = edges(P + 1, u.device)
        uf = torch.cat([u, torch.zeros_like(u[:, :1])], 1)
        adv = edge_diff(torch.einsum("bpq,bq->bp", self.A_adv, uf), i, j) / (P + 1)
        du = edge_diff(uf, i, j)
        diff = -self.a_diff * du
        z = self.alpha * edge_avg(uf, i, j) + self.beta * du + self.c
        g = self.gamma if self.gamma.dim() == 2 else self.gamma[:, None]
        return -adv + diff + g * torch.tanh(z)


class CNWF(LearnedSurrogate):
    name = "cnwf"
    has_forward_model = True

    def __init__(self, mesh: FineMesh, config: SurrogateConfig, domain=None) -> None:
        super().__init__(mesh, config, domain)
        c = config
        ex = {
            "n_coarse": 32,
            "eta": 0.1,
            "nonlinear": True,
            "gamma_frac": 0.5,
            "basis_depth": 2,
            "basis": "attention",
            "basis_moves": True,
            "flux_bound": "sharp",
        }
        ex.update(c.extra)
        c.extra = ex
        for key, known in (("basis", BASIS_HEADS), ("flux_bound", FLUX_BOUNDS)):
            if ex[key] not in known:
                raise UserInputError(
                    f"CNWF extra[{key!r}] must be one of {', '.join(known)}, got {ex[key]!r}"
                )
        self.P = int(ex["n_coarse"])
        self.eta = float(ex["eta"])
        self.nonlinear = bool(ex["nonlinear"])
        self.gamma_frac = float(ex["gamma_frac"])
        if not 0.0 <= self.gamma_frac < 1.0:
            raise UserInputError(f"CNWF gamma_frac must be in [0, 1), got {self.gamma_frac}")
        self.flux_bound = ex["flux_bound"]
        d = c.d_model
        if ex["basis"] == "attention":
            ff = FourierFeatures(
                c.n_fourier, c.fourier_scale, seed=3, scales=c.fourier_scales or None
            )
            self.basis_head = AttentionBasis(
                self.mesh, self.P, d, c.heads, c.rate("basis_head"), ff, bool(ex["basis_moves"])
            )
        else:
            self.basis_head = mlp(
                2 * d, d, self.P, depth=int(ex["basis_depth"]), dropout=c.rate("basis_head")
            )
        self.stream_head = mlp(2 * d, d, 1, depth=3, dropout=c.rate("stream_head"))
        self.edge_head = mlp(2 * 3 + d, d, 4, depth=3, dropout=c.rate("edge_head"))
        self.newton_options = NewtonOptions()
        self._set_dropout_masks()

    def field_modules(self) -> list[nn.Module]:
        return [self.basis_head, self.stream_head, self.edge_head]

    def basis(self, ctx: Context) -> torch.Tensor:
        """Partition of unity `W (B, P+1, n)`."""
        if isinstance(self.basis_head, AttentionBasis):
            logits = self.basis_head(self, ctx)  # (B, n, P)
        else:
            logits = self._head(self.basis_head, ctx)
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
        i, j = edges(P + 1, W.device)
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
        D = graph_laplacian(a_diff, i, j, P + 1)
        L = (self.eta * K_hat + A_adv + D)[:, :P, :P]
        alpha, c = torch.tanh(e[..., 1]), e[..., 3]
        sharp = self.flux_bound in ("sharp", "scaled")
        beta = -torch.sigmoid(e[..., 2]) if sharp else torch.tanh(e[..., 2])
        if self.nonlinear:
            with torch.no_grad():
                if self.flux_bound == "scaled":
                    gamma = scaled_flux_strength((self.eta * K_hat + D)[:, :P, :P], i, j)
                    gamma = self.gamma_frac * gamma
                elif sharp:  # symmetric part of the linear part (the advection is skew there)
                    sym = (self.eta * K_hat + D)[:, :P, :P]
                    lam = torch.linalg.eigvalsh(sym)[:, 0].clamp_min(0.0)
                    gamma = self.gamma_frac * lam / alpha_lipschitz_bound(P + 1)
                else:
                    lam = torch.linalg.eigvalsh(self.eta * K_hat[:, :P, :P])[:, 0].clamp_min(0.0)
                    gamma = self.gamma_frac * lam / lipschitz_bound(P + 1)
        else:
            gamma = torch.zeros(B, dtype=W.dtype, device=W.device)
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
