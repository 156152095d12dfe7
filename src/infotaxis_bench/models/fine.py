"""Torch copies of the fine P1 operators of a mesh (assembled once per mesh with numpy).

`FineMesh` holds the sparse stiffness and consistent mass matrices, cell areas, cell gradients
of the P1 basis `(c, 3, 2)`, lumped weights, node coordinates and the Dirichlet mask (none of
them saved in checkpoints: they are rebuilt from the mesh). Coarse operators `W A W^T` are formed cell by cell from these, never as
dense `n x n`.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse
import torch

from ..geometry import Domain


def _sparse(A, dtype) -> torch.Tensor:
    """scipy sparse -> torch CSR (an order of magnitude faster than COO in `sparse.mm` on CPU;
    autograd flows to the dense operand)."""
    A = A.tocsr()
    A.sort_indices()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*Sparse CSR tensor support is in beta.*")
        return torch.sparse_csr_tensor(
            torch.as_tensor(A.indptr, dtype=torch.long),
            torch.as_tensor(A.indices, dtype=torch.long),
            torch.as_tensor(A.data, dtype=dtype),
            A.shape,
            check_invariants=False,
        )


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
        # (c, n): |c|/3 at (cell, vertex) -- a nodal field's sum over each cell's vertices * |c|/3
        tri = np.asarray(domain.triangles)
        nc = len(tri)
        rows, cols = np.repeat(np.arange(nc), 3), tri.ravel()
        S_t = scipy.sparse.coo_matrix(
            (np.repeat(np.asarray(area) / 3.0, 3), (rows, cols)), shape=(nc, domain.n)
        )
        self.register_buffer("cell_sum_t", _sparse(S_t, dtype), persistent=False)
        # (c, n) each: d/dx and d/dy of a nodal field on each cell (P1 gradients)
        for k, name in enumerate(("grad_x_t", "grad_y_t")):
            G = scipy.sparse.coo_matrix(
                (np.asarray(grad)[:, :, k].ravel(), (rows, cols)), shape=(nc, domain.n)
            )
            self.register_buffer(name, _sparse(G, dtype), persistent=False)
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

    def __deepcopy__(self, memo):
        """Copies share the (constant) mesh tensors; torch cannot deep-copy sparse CSR
        tensors. The buffer dict itself is copied, so `.to()` on a copy leaves the original."""
        new = self.__class__.__new__(self.__class__)
        memo[id(self)] = new
        new.__dict__ = dict(self.__dict__)
        for key in ("_buffers", "_parameters", "_modules", "_non_persistent_buffers_set"):
            if key in new.__dict__:
                new.__dict__[key] = type(self.__dict__[key])(self.__dict__[key])
        return new

    @staticmethod
    def _spmm(A: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
        """`A X^T` along the last axis: sparse `A (m, n)`, `X (..., n)` -> `(..., m)`
        (for symmetric K, M this is `X A`)."""
        shape = X.shape
        flat = X.reshape(-1, shape[-1])
        A = A if A.dtype == X.dtype else A.to(X.dtype)
        out = torch.sparse.mm(A, flat.t()).t()
        return out.reshape(*shape[:-1], A.shape[0])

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
        left = self._spmm(self.cell_sum_t, W)  # (B, P, c): sum over a cell's nodes * |c|/3
        # v . grad(W) per cell, from the fixed sparse cell-gradient matrices
        right = self._spmm(self.grad_x_t, W) * v[:, None, :, 0]
        right = right + self._spmm(self.grad_y_t, W) * v[:, None, :, 1]
        return left @ right.transpose(1, 2)

    def m_norm2(self, e: torch.Tensor) -> torch.Tensor:
        """||e||_M^2 for nodal fields `(B, n)` -> `(B,)`."""
        return (e * self.mass_apply(e)).sum(-1)

    def cell_velocity(self, stream: torch.Tensor) -> torch.Tensor:
        g = torch.einsum("Bca,cad->Bcd", stream[:, self.tri], self.grad)
        return torch.stack([g[..., 1], -g[..., 0]], dim=-1)
