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
        tri = np.asarray(domain.triangles)
        nc = len(tri)
        # the fine advection matrix C(v)_ab = sum_c |c|/3 v_c . grad(phi_b)|_c on the P1
        # node-node pattern: its values are a fixed linear map Q of the cell velocities
        # [v_x; v_y] (2c,) -> (nnz,), so C(v) for a batch is one sparse product
        key = (tri[:, :, None] * domain.n + tri[:, None, :]).ravel()  # (c*9,) row*n+col
        pattern, e = np.unique(key, return_inverse=True)
        rows_p, cols_p = np.divmod(pattern, domain.n)
        crow = np.concatenate([[0], np.cumsum(np.bincount(rows_p, minlength=domain.n))])
        self.register_buffer("adv_crow", torch.as_tensor(crow, dtype=torch.long), persistent=False)
        self.register_buffer("adv_col", torch.as_tensor(cols_p, dtype=torch.long), persistent=False)
        self.register_buffer("adv_row", torch.as_tensor(rows_p, dtype=torch.long), persistent=False)
        # the pattern is symmetric: entry e = (a, b) <-> entry adv_t[e] = (b, a), so C^T has the
        # same CSR pattern with values vals[adv_t]
        adv_t = np.searchsorted(pattern, cols_p * domain.n + rows_p)
        self.register_buffer("adv_t", torch.as_tensor(adv_t, dtype=torch.long), persistent=False)
        # weight of cell c's velocity component k in entry (tri[c, i], tri[c, j]): (c, i, j, k)
        wgt = (np.asarray(area)[:, None, None, None] / 3.0) * np.asarray(grad)[:, None, :, :]
        wgt = np.broadcast_to(wgt, (nc, 3, 3, 2))
        cell = np.broadcast_to(np.arange(nc)[:, None, None], (nc, 3, 3))
        Q = scipy.sparse.coo_matrix(
            (
                np.concatenate([wgt[..., 0].ravel(), wgt[..., 1].ravel()]),
                (np.concatenate([e, e]), np.concatenate([cell.ravel(), nc + cell.ravel()])),
            ),
            shape=(len(pattern), 2 * nc),
        )
        self.register_buffer("adv_q", _sparse(Q, dtype), persistent=False)
        self._blockdiag: dict[tuple, tuple[torch.Tensor, torch.Tensor]] = {}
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

    def advection_values(self, stream: torch.Tensor) -> torch.Tensor:
        """Values `(B, nnz)` of the fine advection matrices C(v) (CSR pattern `adv_crow`,
        `adv_col`) for the cellwise velocity v = rot grad(psi) of `psi (B, n)`."""
        v = self.cell_velocity(stream)  # (B, c, 2)
        return self._spmm(self.adv_q, torch.cat([v[..., 0], v[..., 1]], -1))

    def _block_pattern(self, b: int) -> tuple[torch.Tensor, torch.Tensor]:
        """CSR row pointers and columns of `b` copies of the advection pattern on the
        diagonal of a `(b n, b n)` matrix (the last batch size's is cached)."""
        key = (b, self.adv_col.device)
        if key not in self._blockdiag:
            nnz, n = self.adv_col.numel(), self.n
            off = torch.arange(b, device=self.adv_col.device)[:, None]
            crow = torch.cat(
                [
                    (self.adv_crow[:-1][None] + nnz * off).reshape(-1),
                    self.adv_crow.new_tensor([b * nnz]),
                ]
            )
            self._blockdiag = {key: (crow, (self.adv_col[None] + n * off).reshape(-1))}
        return self._blockdiag[key]

    def advection_coarse(self, W: torch.Tensor, stream: torch.Tensor) -> torch.Tensor:
        """W C W^T for the cellwise velocity v = rot grad(psi) of a nodal stream function
        `psi (B, n)`; `W (B, P, n)` -> `(B, P, P)`.

        C(v)_ab = int phi_a v . grad(phi_b) (v constant per cell). The batch's C(v) are the
        diagonal blocks of one sparse CSR matrix, so C W^T for all draws is one sparse product
        (`_BlockSpmm`, with a hand-written backward: torch's own through CSR values is ~10x
        slower than the whole rest of a training step)."""
        B, P, n = W.shape
        vals = self.advection_values(stream)
        CW = _BlockSpmm.apply(vals, W.transpose(1, 2).reshape(B * n, P), self)
        return W @ CW.reshape(B, n, P)

    def _block_csr(self, vals: torch.Tensor) -> torch.Tensor:
        """The block-diagonal CSR matrix with the rows of `vals (B, nnz)` as its blocks."""
        B = vals.shape[0]
        crow, col = self._block_pattern(B)
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=".*Sparse CSR tensor support is in beta.*")
            return torch.sparse_csr_tensor(
                crow, col, vals.reshape(-1), (B * self.n, B * self.n), check_invariants=False
            )

    def m_norm2(self, e: torch.Tensor) -> torch.Tensor:
        """||e||_M^2 for nodal fields `(B, n)` -> `(B,)`."""
        return (e * self.mass_apply(e)).sum(-1)

    def cell_velocity(self, stream: torch.Tensor) -> torch.Tensor:
        g = torch.einsum("Bca,cad->Bcd", stream[:, self.tri], self.grad)
        return torch.stack([g[..., 1], -g[..., 0]], dim=-1)


class _BlockSpmm(torch.autograd.Function):
    """`blockdiag(C_1..C_B) X` for values `vals (B, nnz)` on the advection pattern and a dense
    `X (B n, P)`. Backward: dX = blockdiag(C_b^T) dY (same pattern, permuted values) and
    dvals[b, e] = <dY[b, row_e], X[b, col_e]>, the product dY X^T sampled on the pattern."""

    @staticmethod
    def forward(ctx, vals, X, mesh):
        ctx.save_for_backward(vals, X)
        ctx.mesh = mesh
        return torch.sparse.mm(mesh._block_csr(vals), X)

    @staticmethod
    def backward(ctx, dY):
        vals, X = ctx.saved_tensors
        mesh = ctx.mesh
        B = vals.shape[0]
        d_vals = d_x = None
        if ctx.needs_input_grad[1]:
            d_x = torch.sparse.mm(mesh._block_csr(vals[:, mesh.adv_t]), dY.contiguous())
        if ctx.needs_input_grad[0]:
            # dY X^T sampled on the pattern (SDDMM): 3-4x faster than gathering both factors
            # at every entry (benchmarks/bench_coarse.py)
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message=".*Sparse CSR tensor support.*")
                pattern = mesh._block_csr(torch.zeros_like(vals))
                d_vals = torch.sparse.sampled_addmm(
                    pattern, dY.contiguous(), X.t().contiguous(), beta=0.0
                )
            d_vals = d_vals.values().reshape(B, -1)
        return d_vals, d_x, None
