"""Vectorised finite-element assembly on triangles, with basix for elements and quadrature.

Everything is a handful of `einsum`s over basix tabulations at the reference quadrature
points; no Python loop over cells. Conventions (kept fixed so any correct P1 code gives the
same discrete solution on the same mesh):

* the load vector of a nodal source `f` is `M f` with `M` the consistent P1 mass matrix;
* a velocity field enters as a nodal P1 field, interpolated at the quadrature points.

Shapes: `points (n, 2)`, `triangles (c, 3)` (counter-clockwise), quadrature points `q`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache, cached_property

import basix
import numpy as np
import scipy.sparse as sp


@cache
def reference_tabulation(
    degree: int, quad_degree: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lagrange basis of `degree` on the reference triangle at a basix quadrature rule.

    Returns `(weights (q,), phi (q, a), dphi (2, q, a))` with `a` the local basis functions in
    basix's order (vertices, then edges (1,2), (0,2), (0,1) for P2).
    """
    element = basix.create_element(
        basix.ElementFamily.P, basix.CellType.triangle, degree, basix.LagrangeVariant.equispaced
    )
    xq, wq = basix.make_quadrature(basix.CellType.triangle, quad_degree)
    tab = element.tabulate(1, xq)  # (derivs, q, a, value)
    return np.asarray(wq), tab[0, :, :, 0].copy(), tab[1:3, :, :, 0].copy()


@dataclass(frozen=True)
class CellGeometry:
    """Affine maps of all cells: x = x0 + J xi. `detJ (c,)`, `invJ (c, 2, 2)`, `x0 (c, 2)`."""

    x0: np.ndarray
    J: np.ndarray
    detJ: np.ndarray
    invJ: np.ndarray

    @classmethod
    def of(cls, points: np.ndarray, triangles: np.ndarray) -> CellGeometry:
        p = points[triangles]  # (c, 3, 2)
        J = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]], axis=-1)  # columns are edges
        detJ = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
        if np.any(detJ <= 0):
            raise ValueError(
                f"{int(np.sum(detJ <= 0))} cells are degenerate or clockwise; "
                "expected counter-clockwise triangles of positive area"
            )
        invJ = np.empty_like(J)
        invJ[:, 0, 0] = J[:, 1, 1]
        invJ[:, 1, 1] = J[:, 0, 0]
        invJ[:, 0, 1] = -J[:, 0, 1]
        invJ[:, 1, 0] = -J[:, 1, 0]
        invJ /= detJ[:, None, None]
        return cls(p[:, 0], J, detJ, invJ)

    def physical_gradients(self, dphi: np.ndarray) -> np.ndarray:
        """Reference gradients `(2, q, a)` -> physical gradients `(c, q, a, 2)`."""
        return np.einsum("ckd,kqa->cqad", self.invJ, dphi)

    def quadrature_points(self, xq: np.ndarray) -> np.ndarray:
        """Reference points `(q, 2)` -> physical points `(c, q, 2)`."""
        return self.x0[:, None, :] + np.einsum("cdk,qk->cqd", self.J, xq)


def scatter(dofs: np.ndarray, local: np.ndarray, shape: tuple[int, int]) -> sp.csr_matrix:
    """Sum local matrices `(c, a, b)` on cell dof maps `dofs (c, a)` into a CSR matrix."""
    rows = np.broadcast_to(dofs[:, :, None], local.shape).ravel()
    cols = np.broadcast_to(dofs[:, None, :], local.shape).ravel()
    return sp.coo_matrix((local.ravel(), (rows, cols)), shape=shape).tocsr()


class CsrPattern:
    """The CSR sparsity pattern of a cell dof map, computed once per mesh.

    Assembling is then one `bincount` of the local matrices `(c, a, b)` into the CSR data
    array (no COO -> CSR conversion, no sorting), and every matrix assembled through the same
    pattern has the same `indptr`/`indices`, so sums of them are sums of data arrays.
    `rows (c, a)`, `cols (c, b)` are the cell dof maps, `shape` the global shape.
    """

    def __init__(self, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]) -> None:
        c, a, b = len(rows), rows.shape[1], cols.shape[1]
        r = np.broadcast_to(np.asarray(rows, dtype=np.int64)[:, :, None], (c, a, b)).ravel()
        k = np.broadcast_to(np.asarray(cols, dtype=np.int64)[:, None, :], (c, a, b)).ravel()
        keys, slot = np.unique(r * shape[1] + k, return_inverse=True)
        self.shape = shape
        self.local_shape = (c, a, b)
        self.slot = slot.ravel()
        self.nnz = len(keys)
        idx = np.int32 if max(shape) < 2**31 - 1 and self.nnz < 2**31 - 1 else np.int64
        self.indices = (keys % shape[1]).astype(idx)
        counts = np.bincount(keys // shape[1], minlength=shape[0])
        self.indptr = np.concatenate([[0], np.cumsum(counts)]).astype(idx)

    def data(self, local: np.ndarray) -> np.ndarray:
        """CSR data `(nnz,)` of the sum of local matrices `(c, a, b)`."""
        if local.shape != self.local_shape:
            raise ValueError(
                f"local matrices must have shape {self.local_shape}, got {local.shape}"
            )
        return np.bincount(self.slot, local.ravel(), self.nnz)

    def matrix(self, data: np.ndarray) -> sp.csr_matrix:
        """CSR matrix with this pattern and `data (nnz,)` (own copies of the index arrays)."""
        m = sp.csr_matrix((data, self.indices.copy(), self.indptr.copy()), shape=self.shape)
        m.has_sorted_indices = True
        return m

    def assemble(self, local: np.ndarray) -> sp.csr_matrix:
        return self.matrix(self.data(local))

    def has_pattern(self, m: sp.spmatrix) -> bool:
        """Whether `m` is a CSR matrix with exactly this pattern."""
        return (
            sp.isspmatrix_csr(m)
            and m.shape == self.shape
            and m.nnz == self.nnz
            and np.array_equal(m.indptr, self.indptr)
            and np.array_equal(m.indices, self.indices)
        )


class P1Space:
    """P1 Lagrange space on a triangle mesh: the fine space of the package.

    Precomputes the geometry and basis tabulations once; assembly methods are pure numpy.
    """

    QUAD_DEGREE = 2  # exact for mass (deg 2), stiffness (deg 0) and P1 advection (deg 2)

    def __init__(self, points: np.ndarray, triangles: np.ndarray) -> None:
        self.points = np.ascontiguousarray(points, dtype=float)
        self.triangles = np.ascontiguousarray(triangles, dtype=np.int64)
        self.n = len(self.points)
        self.geometry = CellGeometry.of(self.points, self.triangles)
        self.wq, self.phi, dphi = reference_tabulation(1, self.QUAD_DEGREE)
        self.grad = self.geometry.physical_gradients(dphi)  # (c, q, 3, 2); constant over q
        self.dx = self.wq[None, :] * self.geometry.detJ[:, None]  # (c, q) quadrature measure
        self.pattern = CsrPattern(self.triangles, self.triangles, (self.n, self.n))
        # P1 gradients are constant per cell, so every form below factors into a reference
        # 3 x 3 (or 3) array from the basix tabulation times per-cell geometry: exact, and far
        # cheaper than summing over the quadrature points cell by cell.
        self._g = self.grad[:, 0]  # (c, 3, 2)
        self._measure = self.dx.sum(axis=1)  # (c,) cell areas
        self._ref_mass = np.einsum("q,qa,qb->ab", self.wq, self.phi, self.phi)  # (3, 3)
        self._ref_int = self.wq @ self.phi  # (3,) reference integrals of phi_a

    def _assemble(self, local: np.ndarray) -> sp.csr_matrix:
        return self.pattern.assemble(local)

    @cached_property
    def K(self) -> sp.csr_matrix:
        """Cached stiffness matrix."""
        return self.stiffness()

    @cached_property
    def M(self) -> sp.csr_matrix:
        """Cached consistent mass matrix."""
        return self.mass()

    @cached_property
    def lumped(self) -> np.ndarray:
        """Lumped node weights m_i = sum_j M_ij (sum to the area of the mesh)."""
        return np.asarray(self.M.sum(axis=1)).ravel()

    def stiffness(self) -> sp.csr_matrix:
        """K_ij = int grad phi_i . grad phi_j."""
        gx, gy = self._g[..., 0], self._g[..., 1]  # (c, 3)
        gg = gx[:, :, None] * gx[:, None, :] + gy[:, :, None] * gy[:, None, :]
        return self._assemble(self._measure[:, None, None] * gg)

    def mass(self) -> sp.csr_matrix:
        """Consistent mass M_ij = int phi_i phi_j."""
        return self._assemble(self.geometry.detJ[:, None, None] * self._ref_mass)

    def advection(self, velocity: np.ndarray) -> sp.csr_matrix:
        """C_ij = int phi_i (v . grad phi_j) for a nodal P1 velocity `velocity (n, 2)`."""
        velocity = np.asarray(velocity, dtype=float)
        if velocity.shape != (self.n, 2):
            raise ValueError(f"velocity must have shape ({self.n}, 2), got {velocity.shape}")
        # int phi_a (sum_k phi_k v_k) . grad phi_b = detJ * sum_k refmass[a, k] v_k . g_b
        w = velocity[self.triangles].transpose(0, 2, 1) @ self._ref_mass.T  # (c, 2, a)
        w *= self.geometry.detJ[:, None, None]
        gx, gy = self._g[..., 0], self._g[..., 1]
        return self._assemble(w[:, 0, :, None] * gx[:, None, :] + w[:, 1, :, None] * gy[:, None, :])

    def constant_advection(self, direction: tuple[float, float]) -> sp.csr_matrix:
        """Advection matrix of a spatially constant velocity (cheaper path, same numbers)."""
        v = np.asarray(direction, dtype=float)
        vg = self.geometry.detJ[:, None] * (self._g @ v)  # (c, b)
        return self._assemble(self._ref_int[None, :, None] * vg[:, None, :])

    def load(self, f: np.ndarray) -> np.ndarray:
        """Load vector `M f` for nodal sources `f (..., n)`."""
        f = np.asarray(f, dtype=float)
        return (self.M @ f.reshape(-1, self.n).T).T.reshape(f.shape)

    def cell_gradients(self, values: np.ndarray) -> np.ndarray:
        """Gradient of a P1 field, constant per cell: values `(..., n)` -> `(..., c, 2)`."""
        g = self.grad[:, 0]  # (c, 3, 2)
        return np.einsum("...ca,cad->...cd", np.asarray(values)[..., self.triangles], g)
