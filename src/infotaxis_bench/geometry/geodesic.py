"""Shortest paths inside Omega: distances from robots to every node, and polylines to follow.

Walls and pillars are holes and slits of the mesh, so a path along mesh edges never crosses
one. Two steps:

* **Distances to every node** (`Geodesic.field`): Dijkstra (`scipy.sparse.csgraph`) on the
  mesh's edge graph augmented with the *flip diagonals* (the segment joining the two vertices
  opposite an interior edge, kept where it crosses that edge, i.e. where it lies inside the two
  cells), so a step may leave a node in up to twice as many directions. Each robot joins the
  graph as an extra node linked to the vertices of its cell. Graph distances are lengths of
  real paths inside Omega, so they never underestimate: a site within a budget by this measure
  is reachable.
* **A path to one site** (`Geodesic.path`): the node chain of that Dijkstra tree, then pulled
  taut (string pulling): from each kept vertex jump to the farthest later vertex it sees (the
  segment crosses no boundary edge and its midpoint is inside Omega). The pulled polyline's
  length is the distance reported for that trip.

Graph distances on unstructured meshes run a few per cent long (the zig-zag of paths made of
edges); the pulled paths are within a fraction of a per cent of the analytic shortest paths
on the test shapes (tests/test_travel_geodesic.py; docs/travel.md).

* **Exact distances between every pair of nodes** (`Geodesic.node_distances`, the geodesic
  ground cost of W2): the straight segment where it stays inside Omega, else the shortest
  chain through the domain's reflex boundary vertices (wall ends, room and pillar corners),
  which is where every shortest path in a polygonal domain turns. Visibility of all pairs is
  found per boundary line (collinear boundary edges together): a pair is blocked when its two
  nodes lie strictly on either side of the line and their segment meets the line within one
  of its edges; a chord between two boundary nodes also needs its midpoint inside Omega. On a
  convex domain every pair sees every other, so the distances are Euclidean to round-off.

Shapes: robot positions `x (R, 2)`, node fields `(R, n)`, a path `(P, 2)` from the robot's
position to its end (`P >= 1`; one point: no move).
"""

from __future__ import annotations

import weakref

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from ..errors import UserInputError

#: the weight of an edge of zero length (csgraph drops explicit zeros)
_TINY = 1e-300
_CACHE: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

#: the most nodes `node_distances` serves: an n x n matrix of float64 (288 MB at 6000)
MAX_NODE_DISTANCE_NODES = 6000

ERR_UNREACHABLE = (
    "{what} lies in a part of the mesh a robot at {x} cannot reach (the mesh has {k} "
    "disconnected parts); robots travel inside Omega only: give a connected domain"
)


def geodesic(domain) -> Geodesic:
    """The `Geodesic` of a domain (built once per domain object and cached)."""
    g = _CACHE.get(domain)
    if g is None:
        g = _CACHE[domain] = Geodesic(domain)
    return g


def _pot_free_sqdist(x: np.ndarray) -> np.ndarray:
    """Squared Euclidean distances `(n, n)` between the rows of `x` (numpy only)."""
    dx = np.subtract.outer(x[:, 0], x[:, 0])
    dy = np.subtract.outer(x[:, 1], x[:, 1])
    return dx * dx + dy * dy


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def polyline_length(path: np.ndarray) -> float:
    """Length of a polyline `(P, 2)` (0 for one point)."""
    p = np.asarray(path, dtype=float)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


def advance(path: np.ndarray, length: float) -> np.ndarray:
    """The first `length` of a polyline `(P, 2)`: its vertices up to there and the point where
    it ends (the whole polyline when it is shorter)."""
    p = np.asarray(path, dtype=float)
    if len(p) < 2:
        return p.copy()
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if length >= cum[-1]:
        return p.copy()
    i = int(np.searchsorted(cum, length, side="right")) - 1  # segment i holds the end
    t = (length - cum[i]) / seg[i] if seg[i] > 0 else 0.0
    end = p[i] + t * (p[i + 1] - p[i])
    return np.vstack([p[: i + 1], end[None]])


def points_along(path: np.ndarray, every: float) -> np.ndarray:
    """Points `(m, 2)` on a polyline at arc lengths `every, 2 every, ...` short of its end
    (the end itself is where the robot measures anyway)."""
    p = np.asarray(path, dtype=float)
    total = polyline_length(p)
    s = np.arange(1, int(np.ceil(total / every))) * every
    s = s[s < total - 1e-12 * max(total, 1.0)]
    if len(s) == 0:
        return np.zeros((0, 2))
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    t = np.where(seg[i] > 0, (s - cum[i]) / np.where(seg[i] > 0, seg[i], 1.0), 0.0)
    return p[i] + t[:, None] * (p[i + 1] - p[i])


class Geodesic:
    """Shortest paths inside one domain's mesh (see the module docstring)."""

    def __init__(self, domain) -> None:
        self.domain = domain
        pts, tri = domain.points, domain.triangles
        n = len(pts)
        self.n = n
        local = np.sort(tri[:, [[0, 1], [1, 2], [2, 0]]], axis=-1).reshape(-1, 2)  # (3c, 2)
        opposite = tri[:, [2, 0, 1]].reshape(-1)  # the vertex opposite each cell edge
        key = local[:, 0].astype(np.int64) * n + local[:, 1]
        order = np.argsort(key, kind="stable")
        ks = key[order]
        edges = np.unique(local, axis=0)
        # interior edges: a key seen twice; its two opposite vertices give the flip diagonal
        twin = np.flatnonzero(ks[1:] == ks[:-1])
        e = local[order[twin]]
        a, b = opposite[order[twin]], opposite[order[twin + 1]]
        pa, pb, p0, p1 = pts[a], pts[b], pts[e[:, 0]], pts[e[:, 1]]
        # the diagonal lies in the two cells iff it crosses the shared edge (convex quad)
        s1 = _cross(p1 - p0, pa - p0) * _cross(p1 - p0, pb - p0)
        s2 = _cross(pb - pa, p0 - pa) * _cross(pb - pa, p1 - pa)
        flips = np.column_stack([a, b])[(s1 < 0) & (s2 < 0)]
        allpairs = np.vstack([edges, flips])
        w = np.linalg.norm(pts[allpairs[:, 0]] - pts[allpairs[:, 1]], axis=1)
        i = np.concatenate([allpairs[:, 0], allpairs[:, 1]])
        j = np.concatenate([allpairs[:, 1], allpairs[:, 0]])
        ww = np.maximum(np.concatenate([w, w]), _TINY)
        self.graph = sp.csr_matrix((ww, (i, j)), shape=(n, n))
        self._coo = (i, j, ww)
        self.n_edges = len(edges)
        self.n_flips = len(flips)
        self.n_parts, self.part = connected_components(self.graph, directed=False)
        be = domain.boundary_edges
        self._wa, self._wb = pts[be[:, 0]], pts[be[:, 1]]
        self._scale = float(domain.diameter)
        self._last: tuple[bytes, tuple] | None = None

    # ---- distances --------------------------------------------------------------------------
    def _solve(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Dijkstra from robots at `x (R, 2)`: distances `(R, n)`, predecessors `(R, n + R)`
        and each robot's cell `(R,)`. The last solve is kept: a move asks for the distances
        and then the paths from the same positions."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        key = x.tobytes()
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        out = self._dijkstra(x)
        self._last = (key, out)
        return out

    def _dijkstra(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        R, n = len(x), self.n
        cells, _ = self.domain.locate(x)
        if np.any(cells < 0):
            bad = x[cells < 0][0]
            raise UserInputError(f"robot position {bad.tolist()} lies outside the domain")
        verts = self.domain.triangles[cells]  # (R, 3)
        w = np.maximum(np.linalg.norm(self.domain.points[verts] - x[:, None], axis=-1), _TINY)
        # the mesh graph's CSR arrays with R rows appended (robot -> its cell's vertices) and
        # the reverse links inserted: one CSR built from arrays, no sparse additions
        rows = np.repeat(n + np.arange(R), 3)
        gi, gj, gw = self._coo
        i = np.concatenate([gi, rows, verts.ravel()])
        j = np.concatenate([gj, verts.ravel(), rows])
        ww = np.concatenate([gw, w.ravel(), w.ravel()])
        g = sp.csr_matrix((ww, (i, j)), shape=(n + R, n + R))
        dist, pred = dijkstra(g, directed=True, indices=n + np.arange(R), return_predecessors=True)
        return dist[:, :n], pred, cells

    def field(self, x: np.ndarray) -> np.ndarray:
        """Graph distances `(R, n)` from robots at `x (R, 2)` to every node (inf: another part
        of a disconnected mesh)."""
        return self._solve(x)[0]

    def paths(self, x: np.ndarray, nodes: np.ndarray, strict: bool = True) -> list:
        """Pulled paths from robot r at `x[r]` to node `nodes[r]`: one `(P, 2)` polyline each,
        starting at `x[r]` and ending at that node. A node another part of the mesh holds is
        refused (`strict`) or gets None."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        nodes = np.asarray(nodes, dtype=np.int64)
        dist, pred, _ = self._solve(x)
        out = []
        for r, node in enumerate(nodes):
            if not np.isfinite(dist[r, node]):
                if not strict:
                    out.append(None)
                    continue
                raise UserInputError(
                    ERR_UNREACHABLE.format(
                        what=f"node {int(node)}", x=x[r].tolist(), k=self.n_parts
                    )
                )
            chain = [int(node)]
            while chain[-1] < self.n:
                chain.append(int(pred[r, chain[-1]]))
            pts = np.vstack([x[r][None], self.domain.points[chain[-2::-1]]])
            out.append(self.pull(pts))
        return out

    def route(self, x: np.ndarray, y: np.ndarray) -> list[np.ndarray]:
        """Paths from `x[r]` to any points `y[r]` inside Omega: the segment where it stays
        inside, else the pulled path through the best vertex of `y`'s cell."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        y = np.atleast_2d(np.asarray(y, dtype=float))
        out: list[np.ndarray | None] = [None] * len(x)
        far = []
        for r in range(len(x)):
            if np.allclose(x[r], y[r], rtol=0, atol=1e-14 * self._scale):
                out[r] = x[r][None].copy()
            elif self._segment_ok(x[r], y[r][None])[0]:
                out[r] = np.vstack([x[r], y[r]])
            else:
                far.append(r)
        if far:
            dist, _, _ = self._solve(x[far])
            cells, _ = self.domain.locate(y[far])
            verts = self.domain.triangles[cells]  # (F, 3)
            leg = np.linalg.norm(self.domain.points[verts] - y[far][:, None], axis=-1)
            total = np.take_along_axis(dist, verts, axis=1) + leg
            best = verts[np.arange(len(far)), np.argmin(total, axis=1)]
            for r, p in zip(far, self.paths(x[far], best), strict=True):
                out[r] = self.pull(np.vstack([p, y[r]]))
        return out  # type: ignore[return-value]

    def check_connected(self, what: str = "the study") -> None:
        """Refuse a mesh in several parts (a robot could not reach every site)."""
        if self.n_parts > 1:
            sizes = np.bincount(self.part)
            raise UserInputError(
                f"{what}: the mesh has {self.n_parts} disconnected parts (of "
                f"{', '.join(map(str, sorted(sizes.tolist(), reverse=True)))} nodes), so some "
                "sites are unreachable from some robots; robots travel inside Omega only: "
                "give a connected domain"
            )

    @property
    def covering_radius(self) -> float:
        """An upper bound on how far any point of Omega lies from its nearest node (the
        largest cell circumradius, capped by the cell's longest edge)."""
        p = self.domain.points[self.domain.triangles]  # (c, 3, 2)
        a = np.linalg.norm(p[:, 1] - p[:, 2], axis=1)
        b = np.linalg.norm(p[:, 2] - p[:, 0], axis=1)
        c = np.linalg.norm(p[:, 0] - p[:, 1], axis=1)
        area2 = np.abs(_cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]))
        circ = a * b * c / np.maximum(2 * area2, 1e-300)
        return float(np.max(np.minimum(circ, np.maximum(np.maximum(a, b), c))))

    # ---- all pairs of nodes -------------------------------------------------------------------
    def node_distances(self) -> np.ndarray:
        """Exact shortest distances `(n, n)` inside Omega between every pair of mesh nodes
        (built once per domain, then kept; see the module docstring). Refused above
        `MAX_NODE_DISTANCE_NODES` nodes and on a mesh in several parts."""
        d = getattr(self, "_node_distances", None)
        if d is None:
            if self.n > MAX_NODE_DISTANCE_NODES:
                raise UserInputError(
                    f"the geodesic ground cost needs the distances between all pairs of mesh "
                    f"nodes (an n x n matrix); the mesh has {self.n:,} nodes, at most "
                    f"{MAX_NODE_DISTANCE_NODES:,}: coarsen the mesh (a larger h) or use the "
                    "Euclidean ground cost"
                )
            self.check_connected("the geodesic ground cost")
            d = self._node_distances = self._all_pairs()
            d.flags.writeable = False
        return d

    def reflex_nodes(self) -> np.ndarray:
        """Boundary nodes whose interior angle exceeds pi (wall ends, inner corners)."""
        pts, tri = self.domain.points, self.domain.triangles
        angle = np.zeros(self.n)
        for k in range(3):
            a, b, c = tri[:, k], tri[:, (k + 1) % 3], tri[:, (k + 2) % 3]
            u, v = pts[b] - pts[a], pts[c] - pts[a]
            ang = np.arctan2(np.abs(_cross(u, v)), np.einsum("ij,ij->i", u, v))
            np.add.at(angle, a, ang)
        return np.flatnonzero(self.domain.boundary & (angle > np.pi + 1e-9))

    def visible(self) -> np.ndarray:
        """`(n, n)` bool: the segment between two nodes stays inside Omega (closed)."""
        pts, n, scale = self.domain.points, self.n, self._scale
        be = self.domain.boundary_edges
        A, B = pts[be[:, 0]], pts[be[:, 1]]
        dvec = B - A
        dvec = dvec / np.linalg.norm(dvec, axis=1, keepdims=True)
        flip = (dvec[:, 0] < 0) | ((dvec[:, 0] == 0) & (dvec[:, 1] < 0))
        dvec[flip] *= -1
        nrm = np.column_stack([-dvec[:, 1], dvec[:, 0]])
        off = np.einsum("ij,ij->i", nrm, A)
        q = 1e-7
        keys = np.column_stack(
            [np.round(dvec[:, 0] / q), np.round(dvec[:, 1] / q), np.round(off / (q * scale))]
        )
        _, line = np.unique(keys, axis=0, return_inverse=True)
        line = line.ravel()
        tol = 1e-10 * scale
        blocked = np.zeros((n, n), dtype=bool)
        for g in range(int(line.max()) + 1):
            es = np.flatnonzero(line == g)
            dv, nv = dvec[es[0]], nrm[es[0]]
            sig = pts @ nv - off[es[0]]
            P, N = np.flatnonzero(sig > tol), np.flatnonzero(sig < -tol)
            if len(P) == 0 or len(N) == 0:
                continue
            u = pts @ dv
            lo = np.minimum(A[es] @ dv, B[es] @ dv)
            hi = np.maximum(A[es] @ dv, B[es] @ dv)
            order = np.argsort(lo)
            lo, hi = lo[order], np.maximum.accumulate(hi[order])  # hi: the reach so far
            sp_, sn = sig[P][:, None], -sig[N][None, :]
            ux = (u[P][:, None] * sn + u[N][None, :] * sp_) / (sp_ + sn)  # where pq meets the line
            k = np.searchsorted(lo, ux + tol, side="right") - 1
            hit = (k >= 0) & (ux <= hi[np.maximum(k, 0)] + tol)
            blocked[np.ix_(P, N)] |= hit
        blocked |= blocked.T
        # chords between boundary nodes: no edge crossed, but possibly outside (across a hole)
        bn = np.flatnonzero(self.domain.boundary)
        i, j = np.triu_indices(len(bn), k=1)
        i, j = bn[i], bn[j]
        keep = ~blocked[i, j]
        i, j = i[keep], j[keep]
        out = ~self.domain.contains(0.5 * (pts[i] + pts[j]))
        blocked[i[out], j[out]] = blocked[j[out], i[out]] = True
        return ~blocked

    def _all_pairs(self) -> np.ndarray:
        pts = self.domain.points
        E = np.sqrt(np.maximum(_pot_free_sqdist(pts), 0.0))
        vis = self.visible()
        R = self.reflex_nodes()
        d = np.where(vis, E, np.inf)
        if len(R) == 0:
            return d
        from scipy.sparse.csgraph import shortest_path

        V = d[:, R]  # (n, m): straight legs from every node to each reflex node it sees
        D = shortest_path(np.where(np.isfinite(V[R]), V[R], 0.0), method="D", directed=False)
        G = np.full_like(V, np.inf)  # node -> (visible reflex) -> ... -> reflex b
        for a in range(len(R)):
            np.minimum(G, V[:, a : a + 1] + D[a][None, :], out=G)
        for b in range(len(R)):  # ... -> reflex b -> node j (where b sees j)
            np.minimum(d, G[:, b : b + 1] + V[:, b][None, :], out=d)
        np.fill_diagonal(d, 0.0)
        return np.minimum(d, d.T)

    # ---- string pulling ---------------------------------------------------------------------
    def sees(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """`(m,)` bool: the straight segment from point `p (2,)` to each of `q (m, 2)` stays
        inside Omega (line of sight; the test string pulling uses)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        return self._segment_ok(np.asarray(p, dtype=float), q)

    def _segment_ok(self, p: np.ndarray, q: np.ndarray) -> np.ndarray:
        """For segments `p -> q[j]` (`q (m, 2)`): True where the segment crosses no boundary
        edge (touching one at a segment's end, or running along one, is allowed; passing
        through a boundary vertex is not) and its midpoint lies inside Omega."""
        lo = np.minimum(p, q.min(0)) - 1e-12 * self._scale
        hi = np.maximum(p, q.max(0)) + 1e-12 * self._scale
        near = np.flatnonzero(
            (np.maximum(self._wa, self._wb) >= lo).all(1)
            & (np.minimum(self._wa, self._wb) <= hi).all(1)
        )
        ok = np.ones(len(q), dtype=bool)
        if len(near):
            A, B = self._wa[near], self._wb[near]
            tol = 1e-10 * self._scale**2
            d = q - p  # (m, 2)
            o1 = _cross(d[:, None], (A - p)[None])  # (m, b)
            o2 = _cross(d[:, None], (B - p)[None])
            e = B - A
            o3 = _cross(e, p - A)[None]  # (1, b)
            o4 = _cross(e[None], q[:, None] - A[None])  # (m, b)

            def sgn(v):
                return np.where(np.abs(v) <= tol, 0, np.sign(v))

            cross = (sgn(o1) * sgn(o2) <= 0) & (sgn(o3) * sgn(o4) < 0)
            ok = ~cross.any(axis=1)
        if ok.any():
            idx = np.flatnonzero(ok)
            ok[idx] = self.domain.contains(0.5 * (p + q[idx]))
        return ok

    def pull(self, path: np.ndarray) -> np.ndarray:
        """A polyline inside Omega pulled taut: from each kept vertex to the farthest later one
        in sight (consecutive vertices always are: they come from the graph)."""
        p = np.asarray(path, dtype=float)
        # drop repeated points (a robot on a node)
        keep = np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=1) > 0])
        p = p[keep]
        if len(p) <= 2:
            return p.copy()
        out, i = [p[0]], 0
        while i < len(p) - 1:
            ok = self._segment_ok(p[i], p[i + 1 :])
            ok[0] = True
            i = i + 1 + int(np.flatnonzero(ok)[-1])
            out.append(p[i])
        return np.asarray(out)
