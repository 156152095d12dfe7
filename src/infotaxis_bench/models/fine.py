"""Torch copies of the fine P1 operators of a mesh (assembled once per mesh with numpy).

`FineMesh` holds the sparse stiffness and consistent mass matrices, cell areas, cell gradients
of the P1 basis `(c, 3, 2)`, lumped weights, node coordinates and the Dirichlet mask (none of
them saved in checkpoints: they are rebuilt from the mesh). Coarse operators `W A W^T` are formed cell by cell from these, never as
dense `n x n`.
"""

from __future__ import annotations

import numpy as np
import torch

from ..geometry import Domain


def _sparse(A, dtype) -> torch.Tensor:
    A = A.tocoo()
    idx = torch.as_tensor(np.vstack([A.row, A.col]), dtype=torch.long)
    return torch.sparse_coo_tensor(
        idx, torch.as_tensor(A.data, dtype=dtype), A.shape, check_invariants=False
    ).coalesce()


class FineMesh(torch.nn.Module):
    def __init__(self, domain: Domain, dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        sp = domain.space
        grad = sp.grad[:, 0]  # (c, 3, 2)
        area = sp.geometry.detJ / 2
        t = lambda a: torch.as_tensor(np.asarray(a), dtype=dtype)  # noqa: E731
        self.register_buffer(
            "tri", torch.as_tensor(domain.triangles, dtype=torch.long), persistent=False
        )
        self.register_buffer("points", t(domain.points), persistent=False)
        self.register_buffer("weights", t(domain.weights), persistent=False)
        self.register_buffer("area", t(area), persistent=False)
        self.register_buffer("grad", t(grad), persistent=False)
        self.register_buffer("boundary", torch.as_tensor(domain.boundary), persistent=False)
        self.register_buffer("K_sparse", _sparse(sp.K, dtype), persistent=False)
        self.register_buffer("M_sparse", _sparse(sp.M, dtype), persistent=False)
        self.n = domain.n
        self.mesh_hash = domain.hash
        scale = np.max(domain.points.max(0) - domain.points.min(0))
        centre = 0.5 * (domain.points.max(0) + domain.points.min(0))
        # coordinates normalised to about [-1, 1] for the networks
        self.register_buffer(
            "nodes_normalised", t((domain.points - centre) / (scale / 2)), persistent=False
        )
        self.register_buffer("centre", t(centre), persistent=False)
        self.length_scale = float(scale / 2)

    def normalise(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.centre) / self.length_scale

    def _spmm(self, A: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
        """Sparse (n, n) times the last axis of `X (..., n)` -> `(..., n)`."""
        shape = X.shape
        flat = X.reshape(-1, shape[-1]).T
        return torch.sparse.mm(A.to(X.dtype), flat).T.reshape(shape)

    def mass_apply(self, f: torch.Tensor) -> torch.Tensor:
        """Consistent mass times nodal fields `f (..., n)` -> `(..., n)`."""
        return self._spmm(self.M_sparse, f)

    def stiffness_coarse(self, W: torch.Tensor) -> torch.Tensor:
        """K_hat = W K W^T for `W (B, P, n)` -> `(B, P, P)` (sparse K, never dense n x n)."""
        return W @ self._spmm(self.K_sparse, W).transpose(1, 2)

    def advection_coarse(self, W: torch.Tensor, stream: torch.Tensor) -> torch.Tensor:
        """W C W^T for the cellwise velocity v = rot grad(psi) of a nodal stream function
        `psi (B, n)`; `W (B, P, n)` -> `(B, P, P)`.

        With v constant per cell, C_ab = int_c phi_a v . grad phi_b = |c|/3 (v . grad phi_b)
        does not depend on a, so W C W^T = (W-sums times |c|/3) @ (W weighted by v.grad phi)^T.
        """
        v = self.cell_velocity(stream)  # (B, c, 2)
        vg = torch.einsum("Bcd,cbd->Bcb", v, self.grad)  # (B, c, 3)
        Wc = W[:, :, self.tri]  # (B, P, c, 3)
        left = Wc.sum(-1) * (self.area / 3.0)
        right = torch.einsum("Bpcb,Bcb->Bpc", Wc, vg)
        return left @ right.transpose(1, 2)

    def m_norm2(self, e: torch.Tensor) -> torch.Tensor:
        """||e||_M^2 for nodal fields `(B, n)` -> `(B,)`."""
        return (e * self.mass_apply(e)).sum(-1)

    def cell_velocity(self, stream: torch.Tensor) -> torch.Tensor:
        g = torch.einsum("Bca,cad->Bcd", stream[:, self.tri], self.grad)
        return torch.stack([g[..., 1], -g[..., 0]], dim=-1)
