"""Steady advection-diffusion  -(1/Pe) Lap u + v . grad u = f  in Omega,  u = g on dOmega.

P1 Galerkin (no stabilisation: at the default meshes the cell Peclet number |v| h Pe / 2 is
below 1). Load `M f` with the consistent mass matrix; velocity as a nodal P1 field.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import SolverError
from .fem import P1Space

RESIDUAL_TOL = 1e-8


class AdvectionDiffusion:
    """Operator and solver on a P1 space with Dirichlet nodes `dirichlet (n,) bool`."""

    def __init__(self, space: P1Space, dirichlet: np.ndarray, pe: float = 10.0) -> None:
        if not pe > 0:
            raise ValueError(f"Peclet number must be positive, got {pe}")
        self.space = space
        self.pe = float(pe)
        self.dirichlet = np.asarray(dirichlet, dtype=bool)
        self.interior = np.flatnonzero(~self.dirichlet)
        self.bnodes = np.flatnonzero(self.dirichlet)
        self.K = space.K
        self.M = space.M
        self._cx = space.constant_advection((1.0, 0.0))
        self._cy = space.constant_advection((0.0, 1.0))

    def matrix(self, velocity: np.ndarray | None = None, direction: tuple[float, float] | None = None):
        """System matrix A = K/Pe + C(v) for a nodal velocity `(n, 2)` or a constant direction."""
        if direction is not None:
            c = direction[0] * self._cx + direction[1] * self._cy
        else:
            c = self.space.advection(velocity)
        return (self.K / self.pe + c).tocsr()

    def solve(
        self,
        f: np.ndarray,
        velocity: np.ndarray | None = None,
        *,
        direction: tuple[float, float] | None = None,
        g: np.ndarray | float = 0.0,
        matrix: sp.csr_matrix | None = None,
    ) -> np.ndarray:
        """Nodal solution `(n,)` (or `(b, n)` for a batch of sources `f (b, n)`)."""
        A = self.matrix(velocity, direction) if matrix is None else matrix
        f = np.asarray(f, dtype=float)
        F = np.atleast_2d(f)
        b = (self.M @ F.T)  # (n, batch)
        ug = np.zeros(self.space.n)
        ug[self.bnodes] = np.broadcast_to(np.asarray(g, dtype=float), (self.space.n,))[self.bnodes]
        I, B = self.interior, self.bnodes
        rhs = b[I] - (A[I][:, B] @ ug[B])[:, None]
        A_II = A[I][:, I].tocsc()
        lu = spla.splu(A_II)
        uI = lu.solve(rhs)
        res = np.linalg.norm(A_II @ uI - rhs) / max(np.linalg.norm(rhs), 1e-300)
        if not np.isfinite(res) or res > RESIDUAL_TOL:
            raise SolverError(f"advection-diffusion solve did not converge: relative residual {res:.2e}")
        U = np.repeat(ug[:, None], F.shape[0], axis=1)
        U[I] = uI
        return U.T[0] if f.ndim == 1 else U.T

    def boundary_outflow(self, u: np.ndarray, f: np.ndarray, velocity=None, direction=None) -> float:
        """Net discrete outflow through the boundary: minus the residual of the Dirichlet rows,
        summed. For g = 0 and a divergence-free velocity it balances the source integral
        sum(M f) to round-off (discrete conservation)."""
        A = self.matrix(velocity, direction)
        r = A @ u - self.M @ f
        return float(-r[self.bnodes].sum())
