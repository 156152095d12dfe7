"""Steady advection-diffusion  -(1/Pe) Lap u + v . grad u = f  in Omega,  u = g on dOmega.

P1 Galerkin (no stabilisation: at the default meshes the cell Peclet number |v| h Pe / 2 is
below 1). Load `M f` with the consistent mass matrix; velocity as a nodal P1 field.

Speed: the stiffness and the two unit-direction advection matrices are assembled once and
share one CSR pattern, so the system matrix of a constant flow is a sum of data arrays; the
interior block `A_II` is gathered from the full data array through a precomputed index map
(no sparse slicing per instance), already in a fill-reducing order computed once from the
pattern, so SuperLU skips its ordering step. `factorize` returns a reusable LU of `A_II`
for callers that solve many sources with the same flow.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import SolverError
from .fem import P1Space

RESIDUAL_TOL = 1e-8
# The P1 pattern is structurally symmetric and the matrices are close to diagonally dominant:
# a minimum-degree ordering of A + A^T with diagonal-preferring threshold pivoting fills in
# less than SuperLU's default (COLAMD) and factorises ~30% faster at the default meshes.
_SPLU_SYMMETRIC = {"diag_pivot_thresh": 0.1, "options": {"SymmetricMode": True}}


class Factorization:
    """LU of the interior block of one system matrix; `solve` as `AdvectionDiffusion.solve`.

    `A_II` is stored in the solver's fill-reducing order `perm` (None: natural order).
    """

    def __init__(self, problem: AdvectionDiffusion, A: sp.csr_matrix) -> None:
        self.problem = problem
        self.A = A
        self.A_II, self.perm = problem._interior_block(A)
        try:
            if self.perm is None:
                self.lu = spla.splu(self.A_II)
            else:  # already ordered: no ordering step, threshold pivoting on the diagonal
                self.lu = spla.splu(self.A_II, permc_spec="NATURAL", **_SPLU_SYMMETRIC)
        except RuntimeError as exc:  # SuperLU: "Factor is exactly singular"
            raise SolverError(f"advection-diffusion matrix is singular ({exc})") from None

    def solve(self, f: np.ndarray, g: np.ndarray | float = 0.0) -> np.ndarray:
        """Nodal solution `(n,)` for `f (n,)`, or `(b, n)` for a batch `f (b, n)`."""
        return self.problem._solve_with(self, f, g)


class AdvectionDiffusion:
    """Operator and solver on a P1 space with Dirichlet nodes `dirichlet (n,) bool`."""

    def __init__(self, space: P1Space, dirichlet: np.ndarray, pe: float = 10.0) -> None:
        if not pe > 0:
            raise ValueError(f"Peclet number must be positive, got {pe}")
        self.space = space
        self.pe = float(pe)
        self.dirichlet = np.asarray(dirichlet, dtype=bool)
        if self.dirichlet.shape != (space.n,):
            raise ValueError(
                f"dirichlet mask must have shape ({space.n},), got {self.dirichlet.shape}"
            )
        self.interior = np.flatnonzero(~self.dirichlet)
        self.bnodes = np.flatnonzero(self.dirichlet)
        self.K = space.K
        self.M = space.M
        self._cx = space.constant_advection((1.0, 0.0))
        self._cy = space.constant_advection((0.0, 1.0))

    @cached_property
    def _M_I(self) -> sp.csr_matrix:
        return self.M[self.interior]

    @cached_property
    def _interior_map(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """`(pos, indices, indptr, perm)`: the CSC pattern of `A_II` in a fill-reducing order
        `perm` computed once from the (shared) pattern, and for each of its entries the
        position in the data array of a full matrix with the space's pattern."""
        P = self.space.pattern
        I = self.interior
        tagged = P.matrix(np.arange(1, P.nnz + 1, dtype=float))  # 1-based: no zeros dropped
        sub = tagged[I][:, I].tocsc()
        # the ordering depends on the pattern only; K_II has it and is cheap to factorise
        perm = np.argsort(
            spla.splu(self.K[I][:, I].tocsc(), permc_spec="MMD_AT_PLUS_A", **_SPLU_SYMMETRIC).perm_c
        )
        sub = sub[perm][:, perm].tocsc()
        sub.sort_indices()
        return (sub.data.astype(np.int64) - 1), sub.indices, sub.indptr, perm

    def _interior_block(self, A: sp.spmatrix) -> tuple[sp.csc_matrix, np.ndarray | None]:
        """`A_II` (ordered by `perm`, or natural order and `None` for a foreign pattern)."""
        if self.space.pattern.has_pattern(A):
            pos, indices, indptr, perm = self._interior_map
            m = len(self.interior)
            return sp.csc_matrix((A.data[pos], indices.copy(), indptr.copy()), shape=(m, m)), perm
        I = self.interior
        return sp.csr_matrix(A)[I][:, I].tocsc(), None

    def matrix(
        self, velocity: np.ndarray | None = None, direction: tuple[float, float] | None = None
    ) -> sp.csr_matrix:
        """System matrix A = K/Pe + C(v) `(n, n)` for a nodal velocity `(n, 2)` or a constant
        direction (spatially constant velocity of that vector)."""
        P = self.space.pattern
        if direction is not None:
            dx, dy = (float(c) for c in direction)
            return P.matrix(self.K.data / self.pe + dx * self._cx.data + dy * self._cy.data)
        if velocity is None:
            raise ValueError("give a nodal velocity (n, 2) or a constant direction")
        return P.matrix(self.K.data / self.pe + self.space.advection(velocity).data)

    def factorize(
        self,
        velocity: np.ndarray | None = None,
        direction: tuple[float, float] | None = None,
        *,
        matrix: sp.csr_matrix | None = None,
    ) -> Factorization:
        """LU factorisation of the system for one flow, to solve many sources with it."""
        return Factorization(self, self.matrix(velocity, direction) if matrix is None else matrix)

    def solve(
        self,
        f: np.ndarray,
        velocity: np.ndarray | None = None,
        *,
        direction: tuple[float, float] | None = None,
        g: np.ndarray | float = 0.0,
        matrix: sp.csr_matrix | None = None,
    ) -> np.ndarray:
        """Nodal solution `(n,)` (or `(b, n)` for a batch of sources `f (b, n)`).

        Raises `SolverError` if the relative residual of the interior system exceeds
        `RESIDUAL_TOL`.
        """
        return self.factorize(velocity, direction, matrix=matrix).solve(f, g)

    def _solve_with(self, fac: Factorization, f: np.ndarray, g: np.ndarray | float) -> np.ndarray:
        f = np.asarray(f, dtype=float)
        F = np.atleast_2d(f)
        if F.ndim != 2 or F.shape[1] != self.space.n:
            raise ValueError(f"sources must have shape (n,) or (b, n) with n = {self.space.n}")
        I, B = self.interior, self.bnodes
        rhs = self._M_I @ F.T  # (interior, batch)
        ug = np.zeros(self.space.n)
        ug[B] = np.broadcast_to(np.asarray(g, dtype=float), (self.space.n,))[B]
        if np.any(ug[B] != 0):
            rhs = rhs - (fac.A[I][:, B] @ ug[B])[:, None]
        if fac.perm is not None:
            rhs = rhs[fac.perm]
        uI = fac.lu.solve(rhs)
        res = np.linalg.norm(fac.A_II @ uI - rhs) / max(np.linalg.norm(rhs), 1e-300)
        if fac.perm is not None:
            uI[fac.perm] = uI.copy()
        if not np.isfinite(res) or res > RESIDUAL_TOL:
            raise SolverError(
                f"advection-diffusion solve did not converge: relative residual {res:.2e} "
                f"> {RESIDUAL_TOL:.0e}"
            )
        U = np.repeat(ug[:, None], F.shape[0], axis=1)
        U[I] = uI
        return U.T[0] if f.ndim == 1 else U.T

    def boundary_outflow(
        self, u: np.ndarray, f: np.ndarray, velocity=None, direction=None
    ) -> float:
        """Net discrete outflow through the boundary: minus the residual of the Dirichlet rows,
        summed. For g = 0 and a divergence-free velocity it balances the source integral
        sum(M f) to round-off (discrete conservation)."""
        A = self.matrix(velocity, direction)
        r = A @ u - self.M @ f
        return float(-r[self.bnodes].sum())
