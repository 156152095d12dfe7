"""The discrete domain Omega^h: a P1 mesh with point location, interpolation and projection.

Shapes: `points (n, 2)`, `triangles (c, 3)`, query points `x (k, 2)`, nodal fields `(..., n)`.
"""

from __future__ import annotations

from functools import cached_property
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ..errors import UserInputError
from ..physics.fem import P1Space
from .mesh import MeshData, load_mesh

_BARY_TOL = 1e-10
_MESHIO_FORMATS = {".vtu": "vtu", ".vtk": "vtk", ".xdmf": "xdmf", ".msh": "gmsh"}
_LOCATE_CHUNK = 2048  # query points per vectorised batch in `locate`


class Domain:
    """A triangulated domain with the P1 space on it.

    `boundary` marks the Dirichlet nodes (all boundary nodes); `edge_groups` holds the tagged
    boundary edges (walls, inlets, outlets).
    """

    def __init__(self, mesh: MeshData) -> None:
        self.mesh = mesh
        self.points = mesh.points
        self.triangles = mesh.triangles
        self.edge_groups = mesh.edge_groups
        self.space = P1Space(self.points, self.triangles)
        self.n = len(self.points)
        self.boundary_edges = np.concatenate(list(mesh.edge_groups.values()))
        self.boundary = np.zeros(self.n, dtype=bool)
        self.boundary[self.boundary_edges.ravel()] = True

    @classmethod
    def build(cls, kind: str, h: float | None = None) -> Domain:
        return cls(load_mesh(kind, h))

    # ---- measures -------------------------------------------------------------------------
    @property
    def hash(self) -> str:
        return self.mesh.hash

    @property
    def weights(self) -> np.ndarray:
        """Lumped node weights (row sums of the consistent mass matrix), `(n,)`."""
        return self.space.lumped

    @cached_property
    def area(self) -> float:
        return float(self.space.geometry.detJ.sum() / 2)

    @cached_property
    def diameter(self) -> float:
        """Largest extent of the bounding box (the length scale for source widths)."""
        return float(np.max(self.points.max(0) - self.points.min(0)))

    @cached_property
    def centroids(self) -> np.ndarray:
        return self.points[self.triangles].mean(axis=1)

    @cached_property
    def _tree(self) -> cKDTree:
        return cKDTree(self.centroids)

    @cached_property
    def _max_cell_radius(self) -> float:
        p = self.points[self.triangles]
        return float(np.max(np.linalg.norm(p - self.centroids[:, None, :], axis=-1)))

    # ---- point location ---------------------------------------------------------------------
    def barycentric(self, cells: np.ndarray, x: np.ndarray) -> np.ndarray:
        """Barycentric coordinates `(k, 3)` of points `x (k, 2)` in cells `(k,)`."""
        g = self.space.geometry
        xi = np.einsum("kij,kj->ki", g.invJ[cells], x - g.x0[cells])
        return np.column_stack([1.0 - xi.sum(1), xi])

    def locate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cell index `(k,)` (-1 outside) and barycentric coordinates `(k, 3)` of points."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        if x.shape[-1] != 2:
            raise UserInputError(f"points must have shape (k, 2), got {x.shape}")
        k = len(x)
        cells = np.full(k, -1, dtype=np.int64)
        bary = np.zeros((k, 3))
        todo = np.arange(k)
        g = self.space.geometry
        # candidates: the cells with the nearest centroids, all tested at once (vectorised);
        # the first candidate (nearest centroid) that contains the point wins
        for nn in (8, 32):
            if len(todo) == 0:
                break
            nn = min(nn, len(self.triangles))
            for s in range(0, len(todo), _LOCATE_CHUNK):  # bounded memory: (chunk, nn, 2)
                t = todo[s : s + _LOCATE_CHUNK]
                _, cand = self._tree.query(x[t], k=nn)
                cand = cand.reshape(len(t), nn)
                xi = np.einsum("tnij,tnj->tni", g.invJ[cand], x[t, None, :] - g.x0[cand])
                b = np.concatenate([1.0 - xi.sum(-1, keepdims=True), xi], axis=-1)  # (t, nn, 3)
                hit = b.min(-1) >= -_BARY_TOL
                found = hit.any(1)
                first = hit.argmax(1)[found]
                cells[t[found]] = cand[found, first]
                bary[t[found]] = b[found, first]
            todo = todo[cells[todo] < 0]
        if len(todo):
            # exhaustive check for the few left (rare: badly shaped neighbourhoods)
            r = self._tree.query_ball_point(x[todo], 2 * self._max_cell_radius)
            for t, cand_list in zip(todo, r, strict=True):
                if not cand_list:
                    continue
                c = np.asarray(cand_list)
                b = self.barycentric(c, np.repeat(x[t][None], len(c), 0))
                ok = np.flatnonzero(b.min(1) >= -_BARY_TOL)
                if len(ok):
                    cells[t], bary[t] = c[ok[0]], b[ok[0]]
        return cells, np.clip(bary, 0.0, 1.0)

    def contains(self, x: np.ndarray) -> np.ndarray:
        return self.locate(x)[0] >= 0

    def _located(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cells, bary = self.locate(x)
        if np.any(cells < 0):
            bad = np.atleast_2d(np.asarray(x, dtype=float))[cells < 0]
            raise UserInputError(
                f"{len(bad)} point(s) lie outside the domain, e.g. {bad[0].tolist()}; "
                "expected points inside Omega (use Domain.project_inside to move them in)"
            )
        return cells, bary

    def interpolation_matrix(self, x: np.ndarray):
        """Sparse `(k, n)` matrix H with `H @ u = u(x)` (barycentric P1 interpolation)."""
        import scipy.sparse as sp

        cells, bary = self._located(x)
        k = len(cells)
        return sp.csr_matrix(
            (bary.ravel(), (np.repeat(np.arange(k), 3), self.triangles[cells].ravel())),
            shape=(k, self.n),
        )

    def interpolate(self, values: np.ndarray, x: np.ndarray) -> np.ndarray:
        """P1 interpolation of nodal `values (..., n)` at points `x (k, 2)` -> `(..., k)`."""
        cells, bary = self._located(x)
        v = np.asarray(values)[..., self.triangles[cells]]  # (..., k, 3)
        return np.einsum("...kv,kv->...k", v, bary)

    def gradient(self, values: np.ndarray, x: np.ndarray) -> np.ndarray:
        """P1 gradient (constant per cell) of `values (..., n)` at `x (k, 2)` -> `(..., k, 2)`."""
        cells, _ = self._located(x)
        grad = self.space.grad[cells, 0]  # (k, 3, 2)
        v = np.asarray(values)[..., self.triangles[cells]]
        return np.einsum("...kv,kvd->...kd", v, grad)

    @cached_property
    def recovery_matrix(self):
        """Sparse `(2n, n)`-like pair mapping nodal values to area-weighted nodal gradients.

        Returns `(Gx, Gy)` with `Gx @ u` the smoothed (Zienkiewicz-Zhu style area average)
        nodal x-derivative of the P1 field `u`.
        """
        import scipy.sparse as sp

        area = self.space.geometry.detJ / 2
        grad = self.space.grad[:, 0]  # (c, 3 local nodes, 2)
        c = len(self.triangles)
        rows = np.repeat(self.triangles, 3, axis=1).ravel()  # target node (each vertex)
        cols = np.tile(self.triangles, (1, 3)).ravel()
        node_area = np.bincount(self.triangles.ravel(), np.repeat(area, 3), self.n)
        out = []
        for d in range(2):
            w = area[:, None, None] * np.broadcast_to(grad[:, None, :, d], (c, 3, 3))
            avg = sp.csr_matrix((w.ravel(), (rows, cols)), (self.n, self.n))
            out.append(sp.diags(1.0 / node_area) @ avg)
        return tuple(out)

    def nodal_gradient(self, values: np.ndarray) -> np.ndarray:
        """Recovered (smoothed) nodal gradient of `values (..., n)` -> `(..., n, 2)`."""
        gx, gy = self.recovery_matrix
        v = np.asarray(values, dtype=float)
        flat = v.reshape(-1, self.n).T
        g = np.stack([(gx @ flat).T, (gy @ flat).T], axis=-1)
        return g.reshape(*v.shape, 2)

    # ---- export -------------------------------------------------------------------------------
    def to_meshio(self, point_data: dict[str, np.ndarray] | None = None):
        """A `meshio.Mesh` of the triangulation (z = 0), with optional nodal fields."""
        import meshio

        pts = np.column_stack([self.points, np.zeros(self.n)])
        return meshio.Mesh(pts, [("triangle", self.triangles)], point_data=dict(point_data or {}))

    def export(self, path: str, point_data: dict[str, np.ndarray] | None = None) -> None:
        """Write the mesh (and nodal fields) for ParaView; the format follows the suffix (.vtu, .xdmf, ...)."""
        from ..paths import atomic_write

        suffix = Path(path).suffix
        mesh = self.to_meshio(point_data)
        atomic_write(path, lambda tmp: mesh.write(tmp, file_format=_MESHIO_FORMATS.get(suffix)))

    # ---- boundary -----------------------------------------------------------------------------
    def _closest_on_boundary(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a = self.points[self.boundary_edges[:, 0]]
        b = self.points[self.boundary_edges[:, 1]]
        ab = b - a
        t = np.einsum("ked,ed->ke", x[:, None, :] - a[None], ab) / np.einsum("ed,ed->e", ab, ab)
        t = np.clip(t, 0.0, 1.0)
        proj = a[None] + t[..., None] * ab[None]
        d2 = np.sum((proj - x[:, None, :]) ** 2, axis=-1)
        e = np.argmin(d2, axis=1)
        k = np.arange(len(x))
        return proj[k, e], np.sqrt(d2[k, e]), e

    def distance_to_boundary(self, x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, dtype=float))
        out = np.empty(len(x))
        for s in range(0, len(x), 256):  # bounded memory: (chunk, edges, 2)
            out[s : s + 256] = self._closest_on_boundary(x[s : s + 256])[1]
        return out

    @cached_property
    def _edge_cell(self) -> np.ndarray:
        """For every boundary edge, the centroid of the cell it belongs to."""
        n = self.n
        local = np.sort(self.triangles[:, [[0, 1], [1, 2], [2, 0]]], axis=-1).reshape(-1, 2)
        keys = local[:, 0] * n + local[:, 1]  # every cell edge, 3 per cell
        order = np.argsort(keys, kind="stable")
        be = np.sort(self.boundary_edges, axis=1)
        pos = order[np.searchsorted(keys[order], be[:, 0] * n + be[:, 1])]
        cells = pos // 3
        return self.centroids[cells]

    def project_inside(self, x: np.ndarray, inset: float = 1e-3) -> np.ndarray:
        """Points inside are returned unchanged; outside points go to the nearest boundary
        point, nudged a fraction `inset` towards the adjacent cell so they lie strictly inside."""
        x = np.array(np.atleast_2d(x), dtype=float)
        out = ~self.contains(x)
        if np.any(out):
            proj, _, e = self._closest_on_boundary(x[out])
            x[out] = proj + inset * (self._edge_cell[e] - proj)
        return x
