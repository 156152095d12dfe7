"""The exact forward map of a source of Gaussian bumps, tabulated for fast likelihoods.

Given the flow `h`, a reading is linear in the source: with `f = sum_k beta_k g^(c_k)`
(`g^(c)` the unit-integral nodal bump of width `w` at centre `c`, `beta` on the simplex),

    u_h(x_i) = sum_k beta_k r_{h,i}(c_k),     r_{h,i}(c) = H_i A_h^{-1} M g^(c) = g^(c) . y_{h,i},

where `y_{h,i} = M_I^T A_II^{-T} H_{i,I}^T` is one adjoint solve per sensor and flow with the
cached LU of the flow's interior system (`physics/advection_diffusion.py`; Dirichlet nodes
carry u = 0, so only the interior block enters). New sensors add columns; old ones never change.

Continuous centres: `r_{h,i}` is tabulated on a regular lattice of centres of spacing
`spacing` (default w / 2) and interpolated by Keys' cubic convolution (a 4 x 4 stencil).
`r(c)` is the bump-smoothed adjoint field, smooth on the scale w; the interpolation error is
measured by `benchmarks/bench_smc.py` and checked against the sensor noise in the tests.

The lattice product `sum_j g_j(c) y_j` at every lattice centre (`product`): `"separable"`
(the default) spreads the nodal values `y_j` onto a regular grid of step `spacing / 2` (or
finer: at most w / 4) with the
tensor-product Lagrange weights of degree 7 (the quadrature is then exact for a bump that is a
polynomial of degree 7 in each coordinate over 8 grid steps), and applies the Gaussian, which is
separable, along each axis of the grid as two matrix products. The bump is smooth on the grid's
scale (4 steps per width), so this agrees with the dense product of the nodal bumps to about
1e-6 of the table's largest value (tested), far under the cubic interpolation's error, at a
fraction of its cost (`reports/benchmarks.md`). `"dense"` is that product, `(L, n) @ (n, k)`,
the reference.

Flows: a scenario with a continuous angle (`flow_param == "theta"`, the circle) is tabulated
on `n_angles` equispaced angles and interpolated linearly in the angle (periodic); a scenario
with a finite family (the hallway's 63 outlet sets) uses its `flow_hypotheses()` exactly.
Nodal fields of individual draws (`fields`) use the same rule: exact solves at the one or two
tabulated flows, combined with the same weights, so the fields are the model the likelihood
uses. The interpolation in angle is the one approximation of the physics; its effect on the
posterior is measured by halving the step (`reports/benchmarks.md`).

Shapes: `n` mesh nodes, `L` lattice centres, `F` tabulated flows, `k` sensors, `P` queries.

Size: one class, `ResponseMap`: the tabulated forward map, whose adjoint solves and lattice
products share the LU factors and lattice it caches; the compiled kernels are
`table_kernels.py`.
"""

from __future__ import annotations

from collections import OrderedDict
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from ..errors import UserInputError

#: Keys' cubic-convolution parameter (a = -1/2: third-order accurate for smooth data)
_KEYS_A = -0.5
#: the lattice products of `ResponseMap.table`
PRODUCTS = ("separable", "dense")
#: the table's adjoint solves: the compiled triangular solves on SuperLU's factors (all
#: right-hand sides at once, `models/table_kernels.py`; the separable product's spreading is then
#: compiled too) or SuperLU's own solve and scipy's sparse product (the reference)
SOLVES = ("compiled", "superlu")
#: the separable product's grid: at most this fraction of the bump width per step (and an
#: integer number of steps per lattice step), and points per axis of the spreading
_GRID_STEP, _SPREAD = 0.25, 8
#: entries of the products' float32 factors under this fraction of their largest are set to 0:
#: a Gaussian's far tail (past 7.4 widths) and an adjoint's upstream decay otherwise hold
#: subnormal floats, which the CPU multiplies 10-100x slower than normal ones (the dense
#: product ran 15x slower for 7 % of its entries subnormal); the change is far under
#: float32's own rounding (6e-8 of the largest)
_FLUSH = 1e-12


def _flush(a: np.ndarray, axis=None) -> np.ndarray:
    """`a` with entries under `_FLUSH` of the largest magnitude (along `axis`) set to 0, in
    place; returns `a`."""
    top = np.max(np.abs(a), axis=axis, keepdims=axis is not None)
    a[np.abs(a) < _FLUSH * top] = 0.0
    return a


def _lagrange(t: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Lagrange weights `(P, len(offsets))` at fractions `t (P,)` of the integer `offsets`."""
    w = np.ones((len(t), len(offsets)))
    for a, oa in enumerate(offsets):
        for b, ob in enumerate(offsets):
            if a != b:
                w[:, a] *= (t - ob) / (oa - ob)
    return w


def _keys(t: np.ndarray) -> np.ndarray:
    """Weights `(..., 4)` of the points at offsets -1, 0, 1, 2 for fractions `t (...)` in [0, 1)."""
    a = _KEYS_A
    s = np.stack([1 + t, t, 1 - t, 2 - t], axis=-1)
    near = ((a + 2) * s - (a + 3)) * s * s + 1
    far = ((a * s - 5 * a) * s + 8 * a) * s - 4 * a
    return np.where(s <= 1, near, far)


class _Tri:
    """A triangular factor's CSC arrays (`ResponseMap._triangle`)."""

    __slots__ = ("data", "indices", "indptr")

    def __init__(self, data, indices, indptr) -> None:
        self.data, self.indices, self.indptr = data, indices, indptr


def lattice_shape(points: np.ndarray, spacing: float) -> tuple[np.ndarray, tuple[int, int]]:
    """The origin and `(nx, ny)` of the centre lattice of step `spacing` over `points (n, 2)`
    (a margin of two steps on every side); nothing is allocated."""
    lo = points.min(0) - 2 * spacing
    hi = points.max(0) + 2 * spacing
    return lo, tuple(int(v) for v in np.ceil((hi - lo) / spacing).astype(int) + 1)


def grid_ratio(spacing: float, width: float) -> int:
    """Grid steps per lattice step of the separable product's spreading grid."""
    return max(2, int(np.ceil(spacing / (_GRID_STEP * width) - 1e-9)))


class ResponseMap:
    """Tabulated readings of unit bumps for one scenario (see the module docstring).

    `spacing` the lattice step (default `scenario.width / 2`), `n_angles` the angle grid of a
    continuous flow (ignored for a finite family), `product` the lattice product
    (`"separable"` or the reference `"dense"`). `flows` replaces the scenario's family by a
    given finite one (the tables are then filled by the caller, `fill`).
    """

    def __init__(
        self,
        scenario,
        spacing: float | None = None,
        n_angles: int = 144,
        product: str = "separable",
        flows: list | None = None,
        solves: str = "compiled",
    ) -> None:
        if product not in PRODUCTS:
            raise UserInputError(
                f"lattice product must be one of {', '.join(PRODUCTS)}, got {product!r}"
            )
        if solves not in SOLVES:
            raise UserInputError(
                f"adjoint solves must be one of {', '.join(SOLVES)}, got {solves!r}"
            )
        self.product, self.solves = product, solves
        self.scenario = scenario
        self.domain = scenario.domain
        self.width = float(scenario.width)
        s = self.width / 2 if spacing is None else float(spacing)
        if not s > 0:
            raise UserInputError(f"lattice spacing must be positive, got {spacing}")
        if not (isinstance(n_angles, int | np.integer) and n_angles >= 4):
            raise UserInputError(f"n_angles must be an integer >= 4, got {n_angles!r}")
        self.spacing = s
        self.continuous = flows is None and scenario.flow_param == "theta"
        if flows is not None:  # a given finite family (`posteriors/smc_learned.py`: one)
            self.flows = list(flows)
        elif self.continuous:
            self.angles = np.arange(n_angles) * 2 * np.pi / n_angles
            self.flows = [scenario.flow(t) for t in self.angles]
        else:
            self.flows = list(scenario.flow_hypotheses())
        self.n_flows = len(self.flows)
        self.origin, self.shape = lattice_shape(self.domain.points, s)  # shape (nx, ny)
        self._factors: OrderedDict[int, object] = OrderedDict()
        # the compiled solves' triangular factors of each flow (SuperLU's `L` and `U` build
        # new matrices on every access) and the interior order of its system
        self._triangles: dict[int, tuple] = {}

    # ---- lattice --------------------------------------------------------------------------
    @cached_property
    def lattice(self) -> np.ndarray:
        """Lattice centres `(nx * ny, 2)`, x-major."""
        gx = self.origin[0] + self.spacing * np.arange(self.shape[0])
        gy = self.origin[1] + self.spacing * np.arange(self.shape[1])
        return np.stack(np.meshgrid(gx, gy, indexing="ij"), -1).reshape(-1, 2)

    @cached_property
    def _active(self) -> np.ndarray:
        """Lattice points near the mesh (others are never in the stencil of a valid centre)."""
        dist, _ = cKDTree(self.domain.points).query(self.lattice)
        return np.flatnonzero(dist <= 3 * self.spacing)

    def bumps(self, centres: np.ndarray) -> np.ndarray:
        """Unnormalised nodal bumps `(P, n)` at centres `(P, 2)`."""
        x, c = self.domain.points, np.asarray(centres, dtype=float).reshape(-1, 2)
        d2 = (c * c).sum(1)[:, None] + (x * x).sum(1)[None] - 2.0 * (c @ x.T)
        return np.exp(np.maximum(d2, 0.0) * (-0.5 / self.width**2))

    @cached_property
    def _unit_bumps(self) -> np.ndarray:
        """`G^ (L_active, n)`: unit-integral bumps at the active lattice points (float32)."""
        g = self.bumps(self.lattice[self._active])
        z = g @ self.domain.weights
        return _flush((g / np.maximum(z, 1e-300)[:, None]).astype(np.float32), axis=1)

    @cached_property
    def _separable(self) -> tuple:
        """The spreading matrix `S (Gx * Gy, n)` onto the grid of step `spacing / r` and the
        Gaussian's factors `Kx (nx, Gx)`, `Ky (ny, Gy)` (float32)."""
        nx, ny = self.shape
        r = grid_ratio(self.spacing, self.width)
        h = self.spacing / r
        gx, gy = r * (nx - 1) + 1, r * (ny - 1) + 1
        pts = self.domain.points
        u = (pts - self.origin) / h
        i0 = np.floor(u).astype(np.int64)
        t = u - i0
        off = np.arange(1 - _SPREAD // 2, _SPREAD // 2 + 1)
        ix, iy = i0[:, 0:1] + off, i0[:, 1:2] + off
        # the lattice's margin of two steps keeps every node's spreading on the grid
        assert ix.min() >= 0 and iy.min() >= 0 and ix.max() < gx and iy.max() < gy
        wx, wy = _lagrange(t[:, 0], off), _lagrange(t[:, 1], off)
        rows = (ix[:, :, None] * gy + iy[:, None, :]).ravel()
        vals = (wx[:, :, None] * wy[:, None, :]).ravel()
        cols = np.repeat(np.arange(len(pts)), _SPREAD * _SPREAD)
        S = sp.csr_matrix((vals.astype(np.float32), (rows, cols)), shape=(gx * gy, len(pts)))
        g = -0.5 * (h / self.width) ** 2
        Kx = np.exp(g * (r * np.arange(nx)[:, None] - np.arange(gx)[None]) ** 2)
        Ky = np.exp(g * (r * np.arange(ny)[:, None] - np.arange(gy)[None]) ** 2)
        return S, _flush(Kx.astype(np.float32), 1), _flush(Ky.astype(np.float32), 1)

    def _product(self, Y: np.ndarray) -> np.ndarray:
        """`G^ Y (L_active, c)`: the unit bumps at the active lattice centres against nodal
        columns `Y (n, c)` (float32; entries under `_FLUSH` of a column's largest are set to 0
        in place)."""
        if Y.size:
            _flush(Y, axis=0)
        if self.product == "dense":
            return self._unit_bumps @ Y
        S, Kx, Ky = self._separable
        (nx, gx), (ny, gy), c = Kx.shape, Ky.shape, Y.shape[1]
        if self.solves == "compiled":  # the spreading by the compiled kernel
            from . import table_kernels

            V = table_kernels.csr_dense(S.indptr, S.indices, S.data, np.ascontiguousarray(Y))
        else:
            V = S @ Y
        V = V.reshape(gx, gy, c)
        if nx * gy * (gx + ny) <= ny * gx * (gy + nx):  # the cheaper order: x first
            A = (Kx @ V.reshape(gx, gy * c)).reshape(nx, gy, c)
            R = np.matmul(Ky[None], A)  # (nx, ny, c)
        else:
            A = np.matmul(Ky[None], V)  # (gx, ny, c)
            R = (Kx @ A.reshape(gx, ny * c)).reshape(nx, ny, c)
        z = self.mass_table[self._active].astype(np.float32)
        return R.reshape(nx * ny, c)[self._active] / z[:, None]

    @cached_property
    def mass_table(self) -> np.ndarray:
        """`Z(c) = sum_j m_j g_j(c)` on the full lattice `(L,)` (0 off the active set)."""
        out = np.zeros(len(self.lattice))
        out[self._active] = self.bumps(self.lattice[self._active]) @ self.domain.weights
        return out

    # ---- stencils -------------------------------------------------------------------------
    def stencil(self, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lattice indices `(P, 16)` and cubic weights `(P, 16)` of centres `(P, 2)`."""
        c = np.asarray(centres, dtype=float).reshape(-1, 2)
        u = (c - self.origin) / self.spacing
        i0 = np.floor(u).astype(np.int64)
        t = u - i0
        nx, ny = self.shape
        ix = np.clip(i0[:, 0:1] + np.arange(-1, 3), 0, nx - 1)  # (P, 4)
        iy = np.clip(i0[:, 1:2] + np.arange(-1, 3), 0, ny - 1)
        wx, wy = _keys(t[:, 0]), _keys(t[:, 1])
        idx = (ix[:, :, None] * ny + iy[:, None, :]).reshape(-1, 16)
        w = (wx[:, :, None] * wy[:, None, :]).reshape(-1, 16)
        return idx, w

    def flow_stencil(self, flow: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tabulated flow indices `(P, 2)` and weights `(P, 2)` of flow parameters `(P,)`:
        angles for a continuous flow (linear, periodic), hypothesis indices otherwise."""
        flow = np.asarray(flow, dtype=float).reshape(-1)
        if not self.continuous:
            j = flow.astype(np.int64)
            return np.stack([j, j], 1), np.stack([np.ones(len(j)), np.zeros(len(j))], 1)
        u = np.mod(flow, 2 * np.pi) * self.n_flows / (2 * np.pi)
        j0 = np.floor(u).astype(np.int64) % self.n_flows
        t = u - np.floor(u)
        return np.stack([j0, (j0 + 1) % self.n_flows], 1), np.stack([1 - t, t], 1)

    def mass(self, centres: np.ndarray) -> np.ndarray:
        """Bump integrals `Z(c) (P,)` at continuous centres (cubic interpolation)."""
        idx, w = self.stencil(centres)
        return np.einsum("pq,pq->p", self.mass_table[idx], w)

    # ---- physics --------------------------------------------------------------------------
    #: with the compiled solves, the flows whose SuperLU factorisation (and system matrices)
    #: stay cached, the most recently used; the tables read their triangular factors, kept
    #: for every flow, and a field solve of an evicted flow factorises it again (SuperLU is
    #: deterministic: the same factors, the same floats). None: every flow's, as before
    #: 2026-12-25. The reference solves (`solves="superlu"`) keep every flow's.
    kept_factors: int | None = 16

    def factor(self, j: int):
        """Cached LU of tabulated flow `j`'s advection-diffusion system."""
        fac = self._factors.get(j)
        if fac is None:
            flow = self.flows[j]
            solver = self.scenario.solver
            if flow.direction is not None:
                fac = solver.factorize(direction=flow.direction)
            else:
                fac = solver.factorize(flow.velocity)
            self._factors[j] = fac
        self._factors.move_to_end(j)
        keep = self.kept_factors
        if self.solves == "compiled" and keep is not None:
            while len(self._factors) > max(1, keep):
                self._factors.popitem(last=False)
        return fac

    def _shared(self, a: np.ndarray) -> np.ndarray:
        """`a` (an index array), or an equal one held already."""
        held = self.__dict__.setdefault("_indices", {})
        key = (a.dtype.str, len(a), a[: min(len(a), 64)].tobytes())
        for b in held.setdefault(key, []):
            if np.array_equal(a, b):
                return b
        b = np.array(a)  # (writable: the compiled solves' signature)
        held[key].append(b)
        return b

    def _triangle(self, j: int) -> tuple:
        """Flow `j`'s `(perm_c, perm_r, U, L, perm)` for the compiled adjoint solves: SuperLU's
        permutations and triangular factors (`_adjoint`) and the interior order `perm` of its
        system (None: natural), kept for every flow."""
        tri = self._triangles.get(j)
        if tri is None:
            fac = self.factor(j)
            lu = fac.lu
            # copies: SuperLU's permutations are views that keep the whole factorisation.
            # The flows share one pattern, so their factors' index arrays are equal as a
            # rule: held once (`_shared`), a third of the factors' bytes
            U, L = lu.U, lu.L
            U = _Tri(U.data, self._shared(U.indices), self._shared(U.indptr))
            L = _Tri(L.data, self._shared(L.indices), self._shared(L.indptr))
            perm_c, perm_r = self._shared(lu.perm_c), self._shared(lu.perm_r)
            tri = self._triangles[j] = (perm_c, perm_r, U, L, fac.perm)
        return tri

    def table(self, x: np.ndarray, out: np.ndarray | None = None, flows=None) -> np.ndarray:
        """Responses `(F, L, k)` (float32) of unit bumps at every lattice centre, read at sensors
        `x (k, 2)` under every tabulated flow (the lattice product by `self.product`), or under
        the tabulated flows of index `flows` only (`(len(flows), L, k)`, in that order); written
        into `out` (a float32 array or view of that shape) if given. Raises `UserInputError`
        for points outside Omega (before anything is written)."""
        x = np.asarray(x, dtype=float).reshape(-1, 2)
        k = len(x)
        flows = np.arange(self.n_flows) if flows is None else np.asarray(flows, dtype=np.int64)
        shape = (len(flows), len(self.lattice), k)
        if out is None:
            out = np.zeros(shape, dtype=np.float32)
        elif out.shape != shape or out.dtype != np.float32:
            raise ValueError(
                f"table: out must be float32 of shape {shape}, got {out.dtype} {out.shape}"
            )
        if k == 0 or not len(flows):
            return out
        Hm = self.domain.interpolation_matrix(x)  # raises for points outside Omega
        solver = self.scenario.solver
        I = solver.interior
        HI = sp.csc_matrix(Hm[:, I].T).toarray()  # (nI, k)
        MIT = solver._M_I.T  # (n, nI); once, not per flow (a transpose is a new matrix)
        # flows in chunks of about 2048 columns (512 for the separable product, whose grid
        # holds 4x the lattice): one large matrix product per chunk
        per = max(1, (2048 if self.product == "dense" else 512) // k)
        for c0 in range(0, len(flows), per):
            js = flows[c0 : c0 + per]
            Y = np.empty((self.domain.n, len(js) * k), dtype=np.float32)
            for q, j in enumerate(js):
                if self.solves == "compiled":
                    tri = self._triangle(int(j))
                    perm = tri[4]
                    rhs = HI if perm is None else HI[perm]
                    z = self._tri_solve(tri, rhs)
                else:
                    fac = self.factor(int(j))
                    perm = fac.perm
                    rhs = HI if perm is None else HI[perm]
                    z = self._adjoint(fac.lu, rhs)
                if perm is not None:
                    z[perm] = z.copy()
                Y[:, q * k : (q + 1) * k] = MIT @ z  # (n, k)
            R = self._product(Y)  # (L_active, chunk k)
            out[c0 : c0 + len(js), self._active] = R.reshape(-1, len(js), k).transpose(1, 0, 2)
        out[:, self._inactive] = 0.0
        return out

    @cached_property
    def _inactive(self) -> np.ndarray:
        return np.setdiff1d(np.arange(len(self.lattice)), self._active)

    def _adjoint(self, lu, rhs: np.ndarray, j: int | None = None) -> np.ndarray:
        """`A^{-T} rhs` for a SuperLU factorisation `Pr A Pc = L U` of `A`: by `self.solves`.
        Compiled: `A^T = Pc U^T L^T Pr`, so `U^T w = Pc^T rhs`, `L^T y = w`, `x = Pr^T y`, with
        `U`'s CSC arrays read as the CSR of the lower `U^T` and `L`'s as the upper `L^T`
        (kept per tabulated flow `j`, when given)."""
        if self.solves == "superlu":
            return lu.solve(rhs, trans="T")
        if j is not None:
            return self._tri_solve(self._triangle(j), rhs)
        return self._tri_solve((lu.perm_c, lu.perm_r, lu.U, lu.L), rhs)

    @staticmethod
    def _tri_solve(tri: tuple, rhs: np.ndarray) -> np.ndarray:
        """`_adjoint`'s compiled solve on the factors `tri` (`_triangle`)."""
        from . import table_kernels

        perm_c, perm_r, U, L = tri[:4]
        W = np.empty(rhs.shape)
        W[perm_c] = rhs
        table_kernels.tri_solve(U.indptr, U.indices, U.data, W, True)
        table_kernels.tri_solve(L.indptr, L.indices, L.data, W, False)
        return W[perm_r]

    def fill(self, Y: np.ndarray) -> np.ndarray:
        """A table `(1, L, k)` (float32) of one flow from its nodal adjoint vectors `Y (n, k)`:
        `r_i(c) = g^(c) . Y[:, i]` at every lattice centre (the lattice product by
        `self.product`), for a forward map given by its adjoints rather than by an FEM
        solve (the learned model of `posteriors/smc_learned.py`)."""
        # a copy: the product flushes its columns' negligible entries in place
        Y = np.array(Y, dtype=np.float32).reshape(self.domain.n, -1)
        out = np.zeros((1, len(self.lattice), Y.shape[1]), dtype=np.float32)
        if Y.shape[1]:
            out[0, self._active] = self._product(Y)
        return out

    def responses(self, table: np.ndarray, flow: np.ndarray, centres: np.ndarray) -> np.ndarray:
        """Readings `(P, k)` of unit bumps at `centres (P, 2)` under flows `flow (P,)`, from a
        `table (F, L, k)` of `table(x)`."""
        F, L, k = table.shape
        ci, cw = self.stencil(centres)
        fi, fw = self.flow_stencil(flow)
        flat = table.reshape(F * L, k)
        if not self.continuous:
            rows, w = fi[:, :1] * L + ci, cw  # (P, 16)
        else:
            rows = (fi[:, :, None] * L + ci[:, None, :]).reshape(len(ci), 32)
            w = (fw[:, :, None] * cw[:, None, :]).reshape(len(ci), 32)
        g = np.take(flat, rows.ravel(), axis=0).reshape(*rows.shape, k)
        return (w.astype(np.float32)[:, None, :] @ g)[:, 0].astype(np.float64)

    def sources(self, centres: np.ndarray, beta: np.ndarray) -> np.ndarray:
        """Nodal sources `(S, n)` of `S` draws with centres `(S, K, 2)` and simplex weights
        `beta (S, K)` (zero weights for absent sources)."""
        S, K, _ = centres.shape
        g = self.bumps(centres.reshape(-1, 2)).reshape(S, K, -1)
        g /= np.maximum(g @ self.domain.weights, 1e-300)[..., None]
        return np.einsum("sk,skn->sn", beta, g)

    def fields(self, sources: np.ndarray, flow: np.ndarray) -> np.ndarray:
        """Nodal fields `(S, n)` of sources `(S, n)` under flows `(S,)`: exact solves at the
        tabulated flows of each draw's stencil, combined with the stencil weights."""
        sources = np.asarray(sources, dtype=float)
        fi, fw = self.flow_stencil(flow)
        out = np.zeros_like(sources)
        for q in range(fi.shape[1]):
            for j in np.unique(fi[:, q]):
                sel = np.flatnonzero((fi[:, q] == j) & (fw[:, q] != 0))
                if len(sel):
                    out[sel] += fw[sel, q, None] * self.factor(int(j)).solve(sources[sel])
        return out
