"""Batched Newton solve of the coarse CNWF residual, with an implicit-function-theorem backward.

Residual on the P interior coarse unknowns `u (B, P)` (the boundary coarse value is pinned to
0 and appended as the last graph node):

    R(u) = L u - gamma * [delta0^T N(u)]_I - b,
    N_e(u) = tanh(alpha_e * s_e + beta_e * d_e + c_e),   s = Avg u_full, d = delta0 u_full,

with `L (B, P, P)` the linear part (diffusion + learned advection + learned diffusion),
`alpha, beta, c (B, E)` per-edge flux coefficients on the complete graph of P+1 nodes,
`gamma (B,)` the (capped) strength of the nonlinear flux, or `(B, E)` one strength per edge
(the CNWF's scale-free bound), and `b (B, P)` the coarse load.

Newton uses the analytic Jacobian, a per-sample backtracking line search on ||R||, a residual
tolerance and an iteration cap; non-convergence is reported in the returned flags, never
hidden. The backward pass solves J^T lam = dL/du at the solution and back-propagates -lam
through R (Kinch et al. 2025; standard implicit differentiation).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import torch


@lru_cache(maxsize=16)
def incidence(n_nodes: int) -> tuple[torch.Tensor, torch.Tensor]:
    """delta0 `(E, n)` of the complete graph (edge (i, j), i < j: u_j - u_i) and Avg = |delta0|/2."""
    i, j = torch.triu_indices(n_nodes, n_nodes, offset=1)
    E = len(i)
    d0 = torch.zeros(E, n_nodes, dtype=torch.float64)
    d0[torch.arange(E), j] = 1.0
    d0[torch.arange(E), i] = -1.0
    return d0, d0.abs() / 2


@lru_cache(maxsize=16)
def _edges(n_nodes: int, device: str) -> tuple[torch.Tensor, torch.Tensor]:
    i, j = torch.triu_indices(n_nodes, n_nodes, offset=1)
    return i.to(device), j.to(device)


def edges(n_nodes: int, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """End nodes `(i, j)`, i < j, of the complete graph's edges, in `incidence`'s row order.

    The graph operators below act through these indices in O(E) instead of through the dense
    `(E, n)` incidence matrix, whose products cost O(E n) and dominate a training step from
    a few dozen coarse functions on (`benchmarks/bench_coarse.py`)."""
    return _edges(int(n_nodes), str(device or "cpu"))


def edge_diff(uf: torch.Tensor, i: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
    """delta0 u: `u_j - u_i` per edge, `uf (B, n)` -> `(B, E)`."""
    return uf[:, j] - uf[:, i]


def edge_avg(uf: torch.Tensor, i: torch.Tensor, j: torch.Tensor) -> torch.Tensor:
    """Avg u: `(u_i + u_j) / 2` per edge -> `(B, E)`."""
    return 0.5 * (uf[:, i] + uf[:, j])


def edge_div(t: torch.Tensor, i: torch.Tensor, j: torch.Tensor, n: int) -> torch.Tensor:
    """delta0^T t: edge values `t (B, E)` -> node sums `(B, n)` (+t at j, -t at i)."""
    out = t.new_zeros(t.shape[0], n)
    return out.index_add(1, j, t).index_add(1, i, t, alpha=-1.0)


def edge_matrix(x: torch.Tensor, i: torch.Tensor, j: torch.Tensor, n: int) -> torch.Tensor:
    """The strictly upper-triangular `(B, n, n)` matrix with edge values `x (B, E)` at (i, j)."""
    out = x.new_zeros(x.shape[0], n * n)
    out[:, i * n + j] = x
    return out.reshape(-1, n, n)


def graph_laplacian(a: torch.Tensor, i: torch.Tensor, j: torch.Tensor, n: int) -> torch.Tensor:
    """delta0^T diag(a) delta0 `(B, n, n)` for edge weights `a (B, E)`."""
    S = edge_matrix(a, i, j, n)
    S = S + S.transpose(1, 2)
    return torch.diag_embed(S.sum(-1)) - S


def lipschitz_bound(n_nodes: int) -> float:
    """Bound on Lip(u -> delta0^T N(u)) for |alpha|,|beta| <= 1 on the complete graph K_n.

    ||delta0|| = sqrt(n), ||Avg|| = sqrt(2 (n - 1)) / 2, tanh is 1-Lipschitz.
    """
    return n_nodes**0.5 * (n_nodes**0.5 + (2 * (n_nodes - 1)) ** 0.5 / 2)


def alpha_lipschitz_bound(n_nodes: int) -> float:
    """Bound on the norm of the part of the nonlinear flux's Jacobian that can break
    monotonicity when beta <= 0: ||delta0^T S diag(alpha) Avg|| <= ||delta0|| ||Avg|| for
    |alpha| <= 1, |S| <= 1 (the beta part, -delta0^T S diag(beta) delta0, is then positive
    semi-definite)."""
    return n_nodes**0.5 * (2 * (n_nodes - 1)) ** 0.5 / 2


@dataclass
class NewtonOptions:
    rtol: float = 1e-5
    atol: float = 1e-9
    max_iter: int = 25


def _full(u: torch.Tensor) -> torch.Tensor:
    return torch.cat([u, torch.zeros_like(u[:, :1])], dim=1)


def _z(uf, alpha, beta, c, i, j):
    return alpha * edge_avg(uf, i, j) + beta * edge_diff(uf, i, j) + c


def residual(u, L, alpha, beta, c, gamma, b):
    P = u.shape[1]
    i, j = edges(P + 1, u.device)
    t = torch.tanh(_z(_full(u), alpha, beta, c, i, j))
    if gamma.dim() == 2:  # one strength per edge
        flux = edge_div(gamma * t, i, j, P + 1)
        return torch.einsum("bpq,bq->bp", L, u) - flux[:, :P] - b
    flux = edge_div(t, i, j, P + 1)  # delta0^T N
    return torch.einsum("bpq,bq->bp", L, u) - gamma[:, None] * flux[:, :P] - b


def jacobian(u, L, alpha, beta, c, gamma):
    """dR/du `(B, P, P)`. The nonlinear part delta0^T diag(sech^2) (diag(alpha) Avg +
    diag(beta) delta0) is assembled from its edge values: with a = alpha sech^2 and
    b = beta sech^2, edge (i, j) adds a/2 + b at (j, j), a/2 - b at (j, i), -(a/2 + b) at
    (i, j) and b - a/2 at (i, i)."""
    P = u.shape[1]
    n = P + 1
    i, j = edges(n, u.device)
    sech2 = 1.0 - torch.tanh(_z(_full(u), alpha, beta, c, i, j)) ** 2  # (B, E)
    per_edge = gamma.dim() == 2
    if per_edge:
        sech2 = gamma * sech2
    a, bb = 0.5 * alpha * sech2, beta * sech2
    up = edge_matrix(a + bb, i, j, n)  # at (i, j): a/2 + b
    vp = edge_matrix(a - bb, i, j, n)  # at (i, j): a/2 - b, enters at (j, i)
    jn = vp.transpose(1, 2) - up + torch.diag_embed(up.sum(-2) - vp.sum(-1))
    if per_edge:
        return L - jn[:, :P, :P]
    return L - gamma[:, None, None] * jn[:, :P, :P]


def newton(L, alpha, beta, c, gamma, b, opts: NewtonOptions | None = None):
    """Solve R(u) = 0. Returns `(u (B,P), converged (B,), iterations (B,), residual_norm (B,))`."""
    opts = opts or NewtonOptions()
    with torch.no_grad():
        u, info = torch.linalg.solve_ex(L, b)  # exact when gamma = 0; a good start otherwise
        u = torch.where((info == 0)[:, None], u, torch.full_like(u, float("nan")))
        tol = opts.atol + opts.rtol * b.norm(dim=1)
        r = residual(u, L, alpha, beta, c, gamma, b)
        rn = r.norm(dim=1)
        iters = torch.zeros(len(b), dtype=torch.long, device=b.device)
        for _ in range(opts.max_iter):
            active = rn > tol
            if not active.any():
                break
            du, info = torch.linalg.solve_ex(jacobian(u, L, alpha, beta, c, gamma), r)
            du = torch.where((info == 0)[:, None], du, torch.zeros_like(du))  # singular: stall
            step = torch.ones_like(rn)
            new_u, new_rn = u, rn
            for _ in range(8):  # backtracking: accept sufficient decrease per sample
                cand = u - step[:, None] * du
                cr = residual(cand, L, alpha, beta, c, gamma, b).norm(dim=1)
                ok = cr < (1 - 1e-4 * step) * rn
                take = ok & active & (new_rn == rn)
                new_u = torch.where(take[:, None], cand, new_u)
                new_rn = torch.where(take, cr, new_rn)
                if bool((ok | ~active).all()):
                    break
                step = torch.where(ok, step, step / 2)
            stalled = active & (new_rn == rn)
            if stalled.all():
                break
            u, rn = new_u, new_rn
            r = residual(u, L, alpha, beta, c, gamma, b)
            iters += active.long()
        converged = torch.isfinite(rn) & (rn <= tol)
    return u, converged, iters, rn


class ImplicitSolve(torch.autograd.Function):
    """u* = argsol R(u; L, alpha, beta, c, gamma, b) = 0 with the IFT backward."""

    @staticmethod
    def forward(ctx, L, alpha, beta, c, gamma, b, opts):
        u, conv, iters, rn = newton(L, alpha, beta, c, gamma, b, opts)
        ctx.save_for_backward(u, L, alpha, beta, c, gamma, b)
        ctx.mark_non_differentiable(conv)
        return u, conv

    @staticmethod
    def backward(ctx, grad_u, _grad_conv):
        u, *inputs = ctx.saved_tensors
        L, alpha, beta, c, gamma, b = inputs
        J = jacobian(u, L, alpha, beta, c, gamma)
        lam = torch.linalg.solve(J.transpose(1, 2), grad_u)
        with torch.enable_grad():
            ins = [t.detach().requires_grad_(ctx.needs_input_grad[k]) for k, t in enumerate(inputs)]
            r = residual(u.detach(), *ins)
            wanted = [t for t in ins if t.requires_grad]
            grads = (
                torch.autograd.grad(r, wanted, grad_outputs=-lam, allow_unused=True)
                if wanted
                else []
            )
        out, it = [], iter(grads)
        for t in ins:
            out.append(next(it) if t.requires_grad else None)
        return (*out, None)


def solve(L, alpha, beta, c, gamma, b, opts: NewtonOptions | None = None):
    """Differentiable coarse solve: `(u (B, P), converged (B,))`."""
    return ImplicitSolve.apply(L, alpha, beta, c, gamma, b, opts or NewtonOptions())
