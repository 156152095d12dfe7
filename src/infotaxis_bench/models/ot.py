"""Cheap debiased entropic OT loss S_eps(a, b) between node measures, for training.

S(a, b) = OT_eps(a, b) - 1/2 OT_eps(a, a) - 1/2 OT_eps(b, b) (Feydy et al. 2019), squared
Euclidean cost, entropic regularisation eps. Made cheap (design note, "Training"):

* Sinkhorn scaling iterations run in float64 under `no_grad` with one Gibbs kernel exp(-C/eps)
  shared by the whole batch, so every iteration is a single GEMM `(B, n) x (n, n)`; no
  unrolled graph is kept;
* the gradient with respect to the predicted measure `a` comes from the dual potentials by the
  envelope theorem: dS/da = f_ab - f_aa (projected on the simplex's tangent space);
* both measures are pooled onto `n_support` fixed support points (k-means clusters of the
  nodes; the mass of a node goes to its cluster, a linear map, so gradients flow to every
  node) — on the 1,294-node disk 384 clusters make each GEMM ~11x cheaper; the pooling moves
  mass by at most the cluster radius, so the loss is a slightly blurred W2 (the evaluation
  metric is always the exact `emd2` on the full mesh).
* measured alternative (see reports/benchmarks.md): truncating the true source's support to
  the nodes holding 1 - 1e-4 of its mass leaves 200-750 of 1,294 nodes, but the per-sample
  kernels it needs turn each iteration into a memory-bound batched mat-vec that was slower
  than the shared-kernel GEMM, so the support is not truncated here.

* `log_domain=True` iterates on log potentials (logsumexp instead of the GEMM): exact where
  `exp(-C/eps)` underflows — on the hallway, where C/eps reaches about 5e3, a large share of
  the kernel is exactly 0 and the scaling form divides by clamped zeros — but far slower on
  CPU; its effect on the hallway loss and its cost are measured by `benchmarks/bench_ot.py`
  (reports/benchmarks.md, "Training OT loss"). Training uses the kernel form.

The returned tensor `(B,)` has the value of S and the gradient of S with respect to `a`.
"""

from __future__ import annotations

import torch


class SinkhornLoss(torch.nn.Module):
    def __init__(
        self,
        points,
        weights=None,
        eps: float = 0.01,
        iters: int = 50,
        sym_iters: int = 15,
        n_support: int | None = 384,
        seed: int = 0,
        log_domain: bool = False,
    ) -> None:
        super().__init__()
        import numpy as np
        from scipy.cluster.vq import kmeans2

        pts = np.asarray(points, dtype=float)
        if n_support is not None and n_support < len(pts):
            centres, label = kmeans2(pts, n_support, seed=seed, minit="++")
            used = np.unique(label)
            remap = -np.ones(n_support, dtype=np.int64)
            remap[used] = np.arange(len(used))
            label = remap[label]
            w = np.ones(len(pts)) if weights is None else np.asarray(weights, dtype=float)
            centres = np.stack(
                [np.bincount(label, w * pts[:, d]) / np.bincount(label, w) for d in range(2)], 1
            )
        else:
            label, centres = np.arange(len(pts)), pts
        self.register_buffer("label", torch.as_tensor(label, dtype=torch.long))
        self.k = len(centres)
        p = torch.as_tensor(centres).double()
        C = torch.cdist(p, p) ** 2
        # the kernel for the scaling form, or its log for the log-domain form (one, not both)
        if log_domain:
            self.register_buffer("logK", -C / eps)
        else:
            self.register_buffer("K", torch.exp(-C / eps))
        self.eps, self.iters, self.sym_iters = eps, iters, sym_iters
        self.log_domain = bool(log_domain)

    def _log(self, x: torch.Tensor) -> torch.Tensor:
        return self.eps * torch.log(x.clamp_min(1e-300))

    def _sym(self, a: torch.Tensor) -> torch.Tensor:
        """Potential f with OT_eps(a, a) = 2 <a, f> (averaged symmetric fixed point)."""
        if self.log_domain:
            la, lu = torch.log(a.clamp_min(1e-300)), torch.zeros_like(a)
            for _ in range(self.sym_iters):
                lu = 0.5 * (lu + la - torch.logsumexp(lu[:, None, :] + self.logK[None], dim=2))
            return self.eps * lu
        u = torch.ones_like(a)
        for _ in range(self.sym_iters):
            u = torch.sqrt(u * a / (u @ self.K).clamp_min(1e-300))
        return self._log(u)

    def pool(self, a: torch.Tensor) -> torch.Tensor:
        """Node measure `(B, n)` -> support measure `(B, k)` (differentiable, linear)."""
        out = torch.zeros(a.shape[0], self.k, dtype=a.dtype, device=a.device)
        return out.index_add_(1, self.label, a)

    @torch.no_grad()
    def parts(self, a: torch.Tensor, b: torch.Tensor):
        """Value and gradient on the support measures `(B, k)`."""
        a64, b64 = a.double(), b.double()
        if self.log_domain:  # exact where exp(-C/eps) underflows (C/eps ~ 5e3 on the hallway)
            la, lb = torch.log(a64.clamp_min(1e-300)), torch.log(b64.clamp_min(1e-300))
            lv = torch.zeros_like(b64)
            for _ in range(self.iters):
                lu = la - torch.logsumexp(lv[:, None, :] + self.logK[None], dim=2)
                lv = lb - torch.logsumexp(lu[:, :, None] + self.logK[None], dim=1)
            f_ab, g_ab = self.eps * lu, self.eps * lv
        else:
            v = torch.ones_like(b64)
            for _ in range(self.iters):
                u = a64 / (v @ self.K).clamp_min(1e-300)
                v = b64 / (u @ self.K).clamp_min(1e-300)
            f_ab, g_ab = self._log(u), self._log(v)
        f_aa, f_bb = self._sym(a64), self._sym(b64)
        value = (
            (a64 * f_ab).sum(1) + (b64 * g_ab).sum(1) - (a64 * f_aa).sum(1) - (b64 * f_bb).sum(1)
        )
        return value, f_ab - f_aa

    def forward(self, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """a (B, n) predicted node probabilities (differentiable), b (B, n) true ones -> (B,)."""
        a, b = self.pool(a), self.pool(b)
        value, grad = self.parts(a.detach(), b)
        value, grad = value.to(a.dtype), grad.to(a.dtype)
        ad = a.detach()
        grad = grad - (grad * ad).sum(1, keepdim=True)
        return value + (a * grad).sum(1) - (ad * grad).sum(1)
