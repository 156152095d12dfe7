"""Steady Stokes flow with Taylor-Hood P2/P1 elements (basix tabulations, vectorised assembly).

    -nu Lap v + grad p = b   in Omega,      div v = 0   in Omega,
    v = g on the Dirichlet boundary (walls, closed outlets, inlets),
    nu dv/dn - p n = 0 on the rest (open outlets: the "do-nothing" condition).

Velocity in continuous P2, pressure in continuous P1 on the same triangles (the inf-sup stable
Taylor-Hood pair; Brezzi & Fortin, "Mixed and Hybrid Finite Element Methods", 1991). Expected
rates for smooth solutions: velocity L2 h^3, H1 h^2, pressure L2 h^2.

P2 degrees of freedom: the mesh vertices `0..n-1` (same numbering as the P1 mesh) followed by
one midpoint per edge `n..n+ne-1`; the local order is basix's (vertices 0, 1, 2, then edges
(1,2), (0,2), (0,1)). Velocities are stored as `(N2, 2)` arrays, `N2 = n + ne`; the saddle-point
system is solved with a sparse direct solver (SuperLU) and its residual is checked.

`stokes_flow` / `stokes_velocity` build the hallway flows: parabolic inflow on the inlet
segments, do-nothing on the open outlets, no-slip everywhere else, scaled so that the mean
speed over Omega (lumped-weight average of |v| at the vertices) is 1.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property

import basix
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import SolverError, UserInputError
from .fem import CellGeometry, reference_tabulation

RESIDUAL_TOL = 1e-9  # relative residual of the saddle-point solve
FLUX_TOL = 1e-6  # relative net flux allowed in Dirichlet data on a closed boundary
QUAD_DEGREE = 2  # exact for P2 stiffness (grad.grad: degree 2) and P1 x div P2 (degree 2)
LOAD_QUAD_DEGREE = 6  # body forces are callables: integrate them accurately
# basix P2 local edges: local dof 3 + k sits on the edge between these local vertices
_LOCAL_EDGES = np.array([[1, 2], [0, 2], [0, 1]])


def _scatter_rect(rows: np.ndarray, cols: np.ndarray, local: np.ndarray, shape) -> sp.csr_matrix:
    """Sum local blocks `(c, a, b)` with row dofs `rows (c, a)`, column dofs `cols (c, b)`."""
    r = np.broadcast_to(rows[:, :, None], local.shape).ravel()
    k = np.broadcast_to(cols[:, None, :], local.shape).ravel()
    return sp.csr_matrix((local.ravel(), (r, k)), shape=shape)


class TaylorHoodSpace:
    """P2 velocity / P1 pressure spaces on a triangle mesh `points (n, 2)`, `triangles (c, 3)`.

    Attributes: `edges (ne, 2)` (sorted vertex pairs), `dofs (c, 6)` P2 cell dof map,
    `dof_points (N2, 2)` P2 node coordinates, `boundary_edge_ids` (edges on one cell only).
    """

    def __init__(self, points: np.ndarray, triangles: np.ndarray) -> None:
        self.points = np.ascontiguousarray(points, dtype=float)
        self.triangles = np.ascontiguousarray(triangles, dtype=np.int64)
        self.n = len(self.points)
        c = len(self.triangles)
        # edge numbering, once, vectorised: 3 local edges per cell, unique by sorted vertex pair
        local = np.sort(self.triangles[:, _LOCAL_EDGES], axis=-1)  # (c, 3, 2)
        keys = local[..., 0] * self.n + local[..., 1]
        self._edge_keys, first, inverse, counts = np.unique(
            keys.ravel(), return_index=True, return_inverse=True, return_counts=True
        )
        if counts.max() > 2:
            raise ValueError("mesh is not a manifold triangulation: an edge has more than 2 cells")
        self.edges = local.reshape(-1, 2)[first]
        self.ne = len(self.edges)
        self.N2 = self.n + self.ne
        self.cell_edges = inverse.reshape(c, 3)
        self.dofs = np.hstack([self.triangles, self.n + self.cell_edges])
        self.boundary_edge_ids = np.flatnonzero(counts == 1)
        self.edge_cell = first // 3  # a cell containing each edge (the only one on the boundary)
        self.dof_points = np.vstack([self.points, self.points[self.edges].mean(axis=1)])
        self.geometry = CellGeometry.of(self.points, self.triangles)
        self.wq, self.phi, dphi = reference_tabulation(2, QUAD_DEGREE)
        _, self.psi, _ = reference_tabulation(1, QUAD_DEGREE)  # P1 at the same points
        self.grad = self.geometry.physical_gradients(dphi)  # (c, q, 6, 2)
        self.dx = self.wq[None, :] * self.geometry.detJ[:, None]  # (c, q)

    # ---- dofs on edges --------------------------------------------------------------------
    def edge_ids(self, edges: np.ndarray) -> np.ndarray:
        """Edge indices `(e,)` of vertex pairs `edges (e, 2)` (any orientation)."""
        e = np.sort(np.asarray(edges, dtype=np.int64).reshape(-1, 2), axis=1)
        keys = e[:, 0] * self.n + e[:, 1]
        pos = np.searchsorted(self._edge_keys, keys)
        pos = np.minimum(pos, self.ne - 1)
        if np.any(self._edge_keys[pos] != keys):
            bad = e[self._edge_keys[pos] != keys][0]
            raise ValueError(f"vertex pair {bad.tolist()} is not an edge of the mesh")
        return pos

    def edge_dofs(self, edges: np.ndarray) -> np.ndarray:
        """Sorted unique P2 dofs (end vertices and midpoints) on the edges `(e, 2)`."""
        e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
        return np.unique(np.concatenate([e.ravel(), self.n + self.edge_ids(e)]))

    @cached_property
    def boundary_dofs(self) -> np.ndarray:
        """All P2 dofs on the boundary of the mesh, sorted."""
        return self.edge_dofs(self.edges[self.boundary_edge_ids])

    def inward_normals(self, edges: np.ndarray) -> np.ndarray:
        """Unit normals `(e, 2)` of boundary edges `(e, 2)`, pointing into the domain."""
        e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
        ids = self.edge_ids(e)
        a, b = self.points[e[:, 0]], self.points[e[:, 1]]
        t = b - a
        nrm = np.column_stack([-t[:, 1], t[:, 0]]) / np.linalg.norm(t, axis=1, keepdims=True)
        inside = self.points[self.triangles[self.edge_cell[ids]]].mean(axis=1) - 0.5 * (a + b)
        return nrm * np.sign(np.einsum("ed,ed->e", nrm, inside))[:, None]

    # ---- assembly ---------------------------------------------------------------------------
    @cached_property
    def stiffness(self) -> sp.csr_matrix:
        """Scalar P2 stiffness `(N2, N2)`: K_ij = int grad phi_i . grad phi_j."""
        local = np.einsum("cq,cqad,cqbd->cab", self.dx, self.grad, self.grad)
        return _scatter_rect(self.dofs, self.dofs, local, (self.N2, self.N2))

    @cached_property
    def divergence(self) -> tuple[sp.csr_matrix, sp.csr_matrix]:
        """`(Bx, By)`, each `(n, N2)`: B_ij = -int psi_i d(phi_j)/dx_d, psi P1, phi P2.

        `-(Bx @ vx + By @ vy)` are the moments of div v against the P1 pressure basis.
        """
        local = -np.einsum("cq,qi,cqad->dcia", self.dx, self.psi, self.grad)
        return tuple(
            _scatter_rect(self.triangles, self.dofs, local[d], (self.n, self.N2)) for d in range(2)
        )

    @cached_property
    def pressure_weights(self) -> np.ndarray:
        """int psi_i over Omega for the P1 pressure basis, `(n,)` (sums to the area)."""
        return np.bincount(
            self.triangles.ravel(), np.repeat(self.geometry.detJ / 6.0, 3), minlength=self.n
        )

    def quadrature(self, degree: int) -> tuple[np.ndarray, np.ndarray]:
        """Physical quadrature points `(c, q, 2)` and weights `(c, q)` of a basix rule."""
        xq, wq = basix.make_quadrature(basix.CellType.triangle, degree)
        dx = wq[None, :] * self.geometry.detJ[:, None]
        return self.geometry.quadrature_points(np.asarray(xq)), dx

    def load(self, body_force: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
        """Load `(N2, 2)`: F_i = int b . phi_i for a body force `b(x (..., 2)) -> (..., 2)`."""
        xq, dx = self.quadrature(LOAD_QUAD_DEGREE)
        _, phi, _ = reference_tabulation(2, LOAD_QUAD_DEGREE)
        b = np.asarray(body_force(xq), dtype=float)
        if b.shape != xq.shape:
            raise ValueError(f"body force must map points (..., 2) to (..., 2), got {b.shape}")
        local = np.einsum("cq,qa,cqd->cad", dx, phi, b)
        dofs = self.dofs.ravel()
        return np.stack([np.bincount(dofs, local[..., d].ravel(), self.N2) for d in range(2)], 1)

    # ---- evaluation (error norms, diagnostics) ----------------------------------------------
    def evaluate(self, velocity: np.ndarray, degree: int) -> tuple[np.ndarray, np.ndarray]:
        """P2 field `(N2, 2)` at a degree-`degree` rule: values `(c, q, 2)`, gradients
        `(c, q, 2, 2)` (`[..., i, j] = d v_i / d x_j`)."""
        _, phi, dphi = reference_tabulation(2, degree)
        v = np.asarray(velocity)[self.dofs]  # (c, 6, 2)
        grad = self.geometry.physical_gradients(dphi)  # (c, q, 6, 2)
        return np.einsum("qa,cai->cqi", phi, v), np.einsum("cqaj,cai->cqij", grad, v)

    def divergence_norm(self, velocity: np.ndarray) -> tuple[float, float]:
        """`(||div v||_L2, ||grad v||_L2)` of a P2 velocity `(N2, 2)` (their ratio is the
        relative discrete divergence)."""
        _, dx = self.quadrature(4)
        _, g = self.evaluate(velocity, 4)
        div = g[..., 0, 0] + g[..., 1, 1]
        grad_norm = np.sqrt(np.sum(dx[..., None, None] * g**2))
        return float(np.sqrt(np.sum(dx * div**2))), float(grad_norm)


@dataclass(frozen=True)
class StokesSolution:
    """Taylor-Hood solution: `velocity (N2, 2)` (P2), `pressure (n,)` (P1), relative residual."""

    space: TaylorHoodSpace
    velocity: np.ndarray
    pressure: np.ndarray
    residual: float

    @property
    def vertex_velocity(self) -> np.ndarray:
        """The P2 velocity at the mesh vertices, `(n, 2)`: the nodal P1 field of the mesh."""
        return self.velocity[: self.space.n]


def solve_stokes(
    space: TaylorHoodSpace,
    dirichlet_dofs: np.ndarray,
    dirichlet_values: np.ndarray | float = 0.0,
    body_force: Callable[[np.ndarray], np.ndarray] | None = None,
    viscosity: float = 1.0,
) -> StokesSolution:
    """Solve the Stokes saddle-point problem.

    `dirichlet_dofs (k,)` P2 dofs where both velocity components are prescribed as
    `dirichlet_values (k, 2)` (or a scalar); every other boundary dof gets the do-nothing
    condition. If no boundary dof is free the Dirichlet data must carry zero net flux and the
    pressure is normalised to `int p = 0`.

    Raises `SolverError` if the relative residual exceeds `RESIDUAL_TOL`.
    """
    if not viscosity > 0:
        raise UserInputError(f"viscosity must be positive, got {viscosity}")
    n, N2 = space.n, space.N2
    D = np.unique(np.asarray(dirichlet_dofs, dtype=np.int64))
    if len(D) and (D[0] < 0 or D[-1] >= N2):
        raise ValueError(f"Dirichlet dofs must lie in [0, {N2}), got range [{D[0]}, {D[-1]}]")
    g = np.zeros((N2, 2))
    g[np.asarray(dirichlet_dofs, dtype=np.int64)] = dirichlet_values
    free = np.setdiff1d(np.arange(N2), D)
    closed = np.isin(space.boundary_dofs, D).all()

    K = viscosity * space.stiffness
    Bx, By = space.divergence
    F = np.zeros((N2, 2)) if body_force is None else space.load(body_force)
    # unknowns: free vx, free vy, pressures (all, or all but vertex 0 on a closed boundary)
    if closed:
        # 1^T B v = -int div v = -(flux through the boundary): it must vanish when no part of
        # the boundary is open; then one continuity row is redundant and p is fixed up to a
        # constant, which we pin at vertex 0 (keeps the matrix sparse) and then shift to mean 0.
        flux = float((Bx[:, D] @ g[D, 0] + By[:, D] @ g[D, 1]).sum())
        scale = float(np.abs(Bx[:, D] @ g[D, 0]).sum() + np.abs(By[:, D] @ g[D, 1]).sum())
        if abs(flux) > FLUX_TOL * max(scale, 1e-300):
            raise UserInputError(
                f"the prescribed velocity has net flux {flux:.3e} through a closed boundary "
                f"(relative {abs(flux) / scale:.1e} > {FLUX_TOL:.0e}); open at least one outlet "
                "(a boundary part without Dirichlet data) or prescribe a balanced inflow"
            )
        prows = np.arange(1, n)
    else:
        prows = np.arange(n)
    Kff, KfD = K[free][:, free], K[free][:, D]
    Bxf, Byf = Bx[prows][:, free], By[prows][:, free]
    rhs_v = [F[free, d] - KfD @ g[D, d] for d in range(2)]
    rhs_p = -(Bx[prows][:, D] @ g[D, 0] + By[prows][:, D] @ g[D, 1])
    S = sp.bmat([[Kff, None, Bxf.T], [None, Kff, Byf.T], [Bxf, Byf, None]], format="csc")
    b = np.concatenate([*rhs_v, rhs_p])
    try:
        x = spla.splu(S).solve(b)
    except RuntimeError as exc:  # SuperLU: "Factor is exactly singular"
        raise SolverError(f"Stokes saddle-point matrix is singular ({exc})") from None
    res = float(np.linalg.norm(S @ x - b) / max(np.linalg.norm(b), 1e-300))
    if not np.isfinite(res) or res > RESIDUAL_TOL:
        raise SolverError(
            f"Stokes solve did not converge: relative residual {res:.2e} > {RESIDUAL_TOL:.0e}"
        )
    m = len(free)
    v = g.copy()
    v[free, 0], v[free, 1] = x[:m], x[m : 2 * m]
    p = np.zeros(n)
    p[prows] = x[2 * m :]
    if closed:
        p -= space.pressure_weights @ p / space.pressure_weights.sum()
    return StokesSolution(space, v, p, res)


# ---- the hallway flows ---------------------------------------------------------------------
def parabolic_inflow(space: TaylorHoodSpace, edges: np.ndarray, peak: float = 1.0):
    """P2 dofs `(k,)` and velocities `(k, 2)` of a parabolic profile on one straight segment.

    The profile is `peak * 4 s (1 - s)` along the unit inward normal, `s` in [0, 1] the
    position along the segment made of the boundary edges `edges (e, 2)`.
    """
    edges = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
    dofs = space.edge_dofs(edges)
    x = space.dof_points[dofs]
    normals = space.inward_normals(edges)
    normal = normals.mean(axis=0)
    normal /= np.linalg.norm(normal)
    if np.any(normals @ normal < 1 - 1e-9):
        raise UserInputError("an inlet must be a single straight boundary segment")
    tangent = np.array([-normal[1], normal[0]])
    t = x @ tangent
    s = (t - t.min()) / (t.max() - t.min())
    return dofs, (peak * 4.0 * s * (1.0 - s))[:, None] * normal[None, :]


def mean_speed(weights: np.ndarray, vertex_velocity: np.ndarray) -> float:
    """Lumped-weight mean of |v| over Omega: `sum_i m_i |v_i| / sum_i m_i`.

    `weights (n,)` lumped node weights, `vertex_velocity (n, 2)`.
    """
    return float(weights @ np.linalg.norm(vertex_velocity, axis=1) / weights.sum())


def stokes_flow(
    domain, inlet_groups: Sequence[str], open_outlet_groups: Sequence[str]
) -> StokesSolution:
    """Taylor-Hood Stokes flow on `domain` (a `geometry.Domain`): parabolic inflow on
    `inlet_groups`, do-nothing on `open_outlet_groups`, no-slip on every other edge group.

    The velocity (and pressure) is scaled so that the lumped-weight mean of |v| over the
    vertices is 1 (dimensionless speed units; the pressure is in units of viscosity * speed /
    length with viscosity 1).
    """
    groups = domain.edge_groups
    inlets, outlets = list(inlet_groups), list(open_outlet_groups)
    for name in inlets + outlets:
        if name not in groups:
            raise UserInputError(
                f"unknown boundary group {name!r}; known: {', '.join(sorted(groups))}"
            )
    if set(inlets) & set(outlets):
        both = sorted(set(inlets) & set(outlets))
        raise UserInputError(f"boundary groups {both} are given both as inlets and as outlets")
    if not inlets:
        raise UserInputError("at least one inlet group is needed to drive the flow")
    if not outlets:
        raise UserInputError(
            "at least one open outlet is needed (with every outlet closed the inflow has "
            "nowhere to go)"
        )
    space = TaylorHoodSpace(domain.points, domain.triangles)
    walls = [e for name, e in groups.items() if name not in inlets and name not in outlets]
    wall_dofs = space.edge_dofs(np.concatenate(walls)) if walls else np.zeros(0, dtype=np.int64)
    inflows = [parabolic_inflow(space, groups[name]) for name in inlets]
    in_dofs = np.concatenate([dofs for dofs, _ in inflows])
    in_vals = np.concatenate([vals for _, vals in inflows])
    # corner dofs shared by an inlet and a wall are no-slip (the profile vanishes there anyway)
    keep = ~np.isin(in_dofs, wall_dofs)
    dofs = np.concatenate([wall_dofs, in_dofs[keep]])
    values = np.concatenate([np.zeros((len(wall_dofs), 2)), in_vals[keep]])
    sol = solve_stokes(space, dofs, values)
    speed = mean_speed(domain.weights, sol.vertex_velocity)
    if not speed > 0:
        raise SolverError("Stokes flow has zero mean speed; cannot scale it to unit mean speed")
    return StokesSolution(space, sol.velocity / speed, sol.pressure / speed, sol.residual)


def stokes_velocity(
    domain, inlet_groups: Sequence[str], open_outlet_groups: Sequence[str]
) -> np.ndarray:
    """Nodal P1 velocity `(n, 2)` (the P2 vertex values) of `stokes_flow`, unit mean speed."""
    return stokes_flow(domain, inlet_groups, open_outlet_groups).vertex_velocity.copy()
