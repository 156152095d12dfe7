"""A user's floor plan as a mesh: polygons checked, meshed with gmsh, cached by content.

Two inputs:

* `PolygonGeometry`: an outer polygon, holes (polygons), the outer boundary's segments tagged
  `inlet_i` / `outlet_i` (segment `j` runs from vertex `j` to vertex `j + 1`, the last back to
  vertex 0; the closing segment is implied), and a mesh size `h`. Hole segments and untagged
  outer segments are the `wall`. `check_polygon_geometry` refuses what gmsh would mesh badly
  or silently: fewer than 3 vertices, repeated vertices, zero area, a self-intersecting
  polygon, a hole outside the domain or touching its boundary, overlapping holes.
* a gmsh `.geo` (meshed here) or `.msh` (read as is) whose physical curve groups are named
  `wall`, `inlet_*` and `outlet_*` (`read_gmsh_file`): a missing `wall`, a boundary edge in no
  group, a group with other names, an inlet or outlet that is not on the boundary are refused.

`MeshData.params` of a user mesh holds `kind = "user"`, `h` and `groups_in_hash = True`, so
the mesh's content hash covers its boundary tags too (two files with the same polygon but
another door tagged give different hashes: flow caches, datasets and checkpoints of one are
refused for the other). Cached under `paths.cache_dir("meshes")`, keyed by a digest of the
geometry (or of the file's bytes) and the gmsh version; `store` is called by the scenario
only after all its checks passed, so nothing is cached for a bad file.
"""

from __future__ import annotations

import hashlib
import json
import signal
import threading
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import has_bool
from ..errors import UserInputError
from ..paths import cache_dir
from .gmsh_script import check_gmsh_file
from .mesh import (
    MESHER_VERSION,
    CurveOffMesh,
    MeshData,
    _extract,
    _gmsh_session,
    mesh_surface,
    read_cached_mesh,
    write_cached_mesh,
)

USER_MESHER_VERSION = 1  # bump when the user meshing changes what it produces
MAX_NODES = 200_000  # estimated from area / h^2; beyond it meshing and the solvers take hours
_REL_TOL = 1e-9  # relative to the geometry's extent: coincident points, touching segments


# ---- polygons -------------------------------------------------------------------------------
def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (
        b[..., 0] - o[..., 0]
    )


def signed_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def segments(poly: np.ndarray) -> np.ndarray:
    """Segments `(m, 2, 2)` of a closed polygon `(m, 2)`: segment j is vertex j -> j + 1."""
    return np.stack([poly, np.roll(poly, -1, axis=0)], axis=1)


def _segments_touch(s: np.ndarray, t: np.ndarray, tol: float) -> np.ndarray:
    """Bool `(a, b)`: segment `s[i]` and `t[j]` intersect or come within `tol` (closed)."""
    p, q = s[:, None, 0], s[:, None, 1]
    r, u = t[None, :, 0], t[None, :, 1]
    d1, d2 = _cross(p, q, r), _cross(p, q, u)
    d3, d4 = _cross(r, u, p), _cross(r, u, q)
    proper = (d1 * d2 < 0) & (d3 * d4 < 0)

    def point_seg(x, a, b):  # distance of points x to segments a-b (broadcast)
        ab = b - a
        L = np.maximum(np.sum(ab * ab, -1), 1e-300)
        tt = np.clip(np.sum((x - a) * ab, -1) / L, 0, 1)
        return np.linalg.norm(a + tt[..., None] * ab - x, axis=-1)

    near = (
        (point_seg(r, p, q) <= tol)
        | (point_seg(u, p, q) <= tol)
        | (point_seg(p, r, u) <= tol)
        | (point_seg(q, r, u) <= tol)
    )
    return proper | near


def as_polygon(what: str, value) -> np.ndarray:
    """Vertices `(m, 2)` of a polygon given as `[[x, y], ...]` (closing vertex optional)."""
    if has_bool(value):
        raise UserInputError(f"{what} must be a list of [x, y] pairs of numbers, not booleans")
    try:
        poly = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise UserInputError(f"{what} must be a list of [x, y] pairs of numbers") from None
    if poly.ndim != 2 or poly.shape[1] != 2:
        raise UserInputError(f"{what} must be a list of [x, y] pairs, got shape {poly.shape}")
    if not np.all(np.isfinite(poly)):
        raise UserInputError(f"{what} has NaN or infinite coordinates")
    if len(poly) >= 2 and np.array_equal(poly[0], poly[-1]):
        poly = poly[:-1]  # an explicitly closed polygon
    if len(poly) < 3:
        raise UserInputError(
            f"{what} is not a closed polygon: it needs at least 3 distinct vertices, got "
            f"{len(poly)}"
        )
    return poly


def check_simple(what: str, poly: np.ndarray, tol: float) -> None:
    """Refuse repeated vertices, zero area and self-intersection (one line, naming segments)."""
    seg = segments(poly)
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
    if np.any(length <= tol):
        j = int(np.argmin(length))
        raise UserInputError(
            f"{what} is not a closed simple polygon: segment {j} has zero length (vertex "
            f"{j} {poly[j].tolist()} is repeated)"
        )
    m = len(poly)
    hit = _segments_touch(seg, seg, tol)
    i, j = np.triu_indices(m, 1)
    adjacent = (j == i + 1) | ((i == 0) & (j == m - 1))
    bad = hit[i, j] & ~adjacent
    # adjacent segments may only share their common vertex: a fold back along the previous
    # segment is an overlap
    a, b = seg[:, 1] - seg[:, 0], np.roll(seg[:, 1] - seg[:, 0], -1, axis=0)
    cosang = np.sum(a * b, 1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    folded = (np.abs(_cross(np.zeros(2), a, b)) <= tol * np.linalg.norm(a, axis=1)) & (cosang < 0)
    if np.any(bad) or np.any(folded):
        if np.any(bad):
            k = int(np.flatnonzero(bad)[0])
            pair = (int(i[k]), int(j[k]))
        else:
            k = int(np.flatnonzero(folded)[0])
            pair = (k, (k + 1) % m)
        raise UserInputError(
            f"{what} is self-intersecting: segments {pair[0]} and {pair[1]} cross or overlap "
            "(list the vertices in order along the boundary, without crossings)"
        )
    if abs(signed_area(poly)) <= tol * tol:
        raise UserInputError(f"{what} has zero area")


def points_in_polygon(x: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Bool `(k,)`: points `x (k, 2)` strictly inside `poly (m, 2)` (even-odd rule)."""
    from matplotlib.path import Path as MplPath

    return MplPath(poly).contains_points(np.atleast_2d(x))


def distance_to_polygon(x: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance `(k,)` of points `x (k, 2)` to the boundary of `poly`."""
    seg = segments(poly)
    a, b = seg[None, :, 0], seg[None, :, 1]
    xx = np.atleast_2d(x)[:, None, :]
    ab = b - a
    t = np.clip(np.sum((xx - a) * ab, -1) / np.sum(ab * ab, -1), 0, 1)
    return np.min(np.linalg.norm(a + t[..., None] * ab - xx, axis=-1), axis=1)


@dataclass
class PolygonGeometry:
    """A checked floor plan: `outer (m, 2)`, `holes` list of `(k, 2)`, `tags` segment -> name."""

    outer: np.ndarray
    holes: list[np.ndarray]
    tags: dict[int, str]
    h: float
    source: str = ""  # where it came from (for messages)
    extra: dict = field(default_factory=dict)

    @property
    def extent(self) -> float:
        return float(np.max(self.outer.max(0) - self.outer.min(0)))

    @property
    def area(self) -> float:
        return abs(signed_area(self.outer)) - sum(abs(signed_area(p)) for p in self.holes)

    def digest(self) -> str:
        """Digest of what the mesh depends on (names the cache file)."""
        try:
            import gmsh

            gv = gmsh.__version__
        except ImportError:  # pragma: no cover
            gv = "none"
        blob = {
            "outer": self.outer.tolist(),
            "holes": [p.tolist() for p in self.holes],
            "tags": {str(k): v for k, v in sorted(self.tags.items())},
            "h": self.h,
            "mesher": [MESHER_VERSION, USER_MESHER_VERSION],
            "gmsh": gv,
        }
        return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()[:16]


def check_polygon_geometry(geo: PolygonGeometry) -> None:
    """All checks of a floor plan; raises a one-line `UserInputError` naming the problem."""
    tol = _REL_TOL * max(geo.extent, 1e-300)
    where = f"{geo.source}: " if geo.source else ""
    check_simple(f"{where}the outer polygon", geo.outer, tol)
    outer_seg = segments(geo.outer)
    for k, hole in enumerate(geo.holes):
        what = f"{where}hole {k}"
        check_simple(what, hole, tol)
        inside = points_in_polygon(hole, geo.outer)
        touch = _segments_touch(segments(hole), outer_seg, tol)
        if not inside.all() or touch.any():
            raise UserInputError(
                f"{what} is not inside the domain: it must lie strictly inside the outer "
                "polygon without touching its boundary"
            )
    for a in range(len(geo.holes)):
        for b in range(a + 1, len(geo.holes)):
            pa, pb = geo.holes[a], geo.holes[b]
            if (
                _segments_touch(segments(pa), segments(pb), tol).any()
                or points_in_polygon(pa, pb).any()
                or points_in_polygon(pb, pa).any()
            ):
                raise UserInputError(
                    f"{where}holes {a} and {b} overlap or touch; merge them into one polygon "
                    "or move them apart"
                )
    m = len(geo.outer)
    for seg in geo.tags:
        if not 0 <= seg < m:
            raise UserInputError(
                f"{where}boundary tag on segment {seg}, but the outer polygon has segments "
                f"0..{m - 1}"
            )
    if not (np.isfinite(geo.h) and geo.h > 0):
        raise UserInputError(f"{where}mesh size h must be a positive number, got {geo.h!r}")
    if geo.h > geo.extent / 4:
        raise UserInputError(
            f"{where}mesh size h={geo.h:g} is too coarse for a domain of extent "
            f"{geo.extent:g} (at most extent / 4 = {geo.extent / 4:g})"
        )
    est = 1.3 * geo.area / geo.h**2  # about 1.3 / h^2 nodes per unit area (Frontal-Delaunay)
    if est > MAX_NODES:
        raise UserInputError(
            f"{where}mesh size h={geo.h:g} gives about {est:,.0f} nodes (more than "
            f"{MAX_NODES:,}); choose a larger h"
        )


# ---- meshing ---------------------------------------------------------------------------------
def _mesh_polygon(geo: PolygonGeometry) -> MeshData:
    gmsh = _gmsh_session()
    try:
        gmsh.model.add("user")
        g = gmsh.model.geo
        h = geo.h

        def loop(poly):
            pts = [g.addPoint(float(x), float(y), 0.0, h) for x, y in poly]
            lines = [g.addLine(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]
            return lines, g.addCurveLoop(lines)

        outer_lines, outer_loop = loop(geo.outer)
        hole_lines, hole_loops = [], []
        for hole in geo.holes:
            lines, lp = loop(hole)
            hole_lines += lines
            hole_loops.append(lp)
        surf = g.addPlaneSurface([outer_loop, *hole_loops])
        g.synchronize()
        wall = [c for i, c in enumerate(outer_lines) if i not in geo.tags] + hole_lines
        names = {1: "wall"}
        gmsh.model.addPhysicalGroup(1, wall, 1, name="wall")
        by_name: dict[str, list[int]] = {}
        for seg, name in geo.tags.items():
            by_name.setdefault(name, []).append(outer_lines[seg])
        for k, (name, curves) in enumerate(sorted(by_name.items())):
            gmsh.model.addPhysicalGroup(1, curves, 10 + k, name=name)
            names[10 + k] = name
        points, tris, groups = mesh_surface(gmsh, surf, h, names)
    finally:
        gmsh.finalize()
    return MeshData(points, tris, groups, {"kind": "user", "h": geo.h, "groups_in_hash": True})


def _cache_path(digest: str) -> Path:
    return cache_dir("meshes") / f"user-{digest}.npz"


def store_mesh(mesh: MeshData, digest: str) -> None:
    """Write `mesh` to the cache under `digest` (after the caller's checks passed)."""
    path = _cache_path(digest)
    if not _readable(path):  # none yet, or a corrupt one (said "rebuilding it"): rewritten
        write_cached_mesh(path, mesh)


def _readable(path: Path) -> bool:
    """Whether `path` holds a mesh `read_cached_mesh` accepts (quietly)."""
    if not path.exists():
        return False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return read_cached_mesh(path, {}) is not None


def polygon_mesh(geo: PolygonGeometry) -> tuple[MeshData, str]:
    """The mesh of a checked floor plan (from the cache when there) and its cache digest."""
    digest = geo.digest()
    params = {"kind": "user", "h": geo.h, "groups_in_hash": True}
    mesh = read_cached_mesh(_cache_path(digest), params)
    return (mesh if mesh is not None else _mesh_polygon(geo)), digest


# ---- gmsh files --------------------------------------------------------------------------------
GROUP_PREFIXES = ("inlet_", "outlet_")


def _boundary_edges(triangles: np.ndarray, n: int) -> set[int]:
    """Keys `a * n + b` (a < b) of the edges on exactly one triangle."""
    e = np.sort(triangles[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
    keys, counts = np.unique(e[:, 0] * n + e[:, 1], return_counts=True)
    return set(keys[counts == 1].tolist())


def check_groups(mesh: MeshData, source: str) -> None:
    """Physical groups of a gmsh file: `wall` present, names known, every group on the
    boundary, every boundary edge in exactly one group."""
    names = sorted(mesh.edge_groups)
    if "wall" not in names:
        raise UserInputError(
            f"{source}: no physical curve group named 'wall' (found: {', '.join(names) or 'none'})"
            "; name the walls 'wall' and the openings 'inlet_*' / 'outlet_*'"
        )
    other = [g for g in names if g != "wall" and not g.startswith(GROUP_PREFIXES)]
    if other:
        raise UserInputError(
            f"{source}: unknown physical group(s) {', '.join(other)}; curve groups must be "
            "named 'wall', 'inlet_*' or 'outlet_*'"
        )
    n = len(mesh.points)
    boundary = _boundary_edges(mesh.triangles, n)
    owner: dict[int, str] = {}
    for name in names:
        e = np.sort(mesh.edge_groups[name], axis=1)
        keys = set((e[:, 0] * n + e[:, 1]).tolist())
        off = keys - boundary
        if off:
            raise UserInputError(
                f"{source}: group {name!r} is not on the boundary ({len(off)} of its "
                f"{len(keys)} edges are inside the domain or not mesh edges)"
            )
        both = keys & owner.keys()
        if both:
            raise UserInputError(
                f"{source}: {len(both)} boundary edges are in both {owner[next(iter(both))]!r} "
                f"and {name!r}; put each boundary curve into one group"
            )
        owner.update(dict.fromkeys(keys, name))
    tagged = set(owner)
    missing = boundary - tagged
    if missing:
        k = next(iter(missing))
        at = ((mesh.points[k // n] + mesh.points[k % n]) / 2).round(6).tolist()
        raise UserInputError(
            f"{source}: {len(missing)} boundary edges are in no physical group (one at {at}); "
            "put every boundary curve into 'wall', 'inlet_*' or 'outlet_*'"
        )


TRIAL_NODES = 4000  # the coarse trial mesh a .geo's node count is estimated from
NODES_PER_AREA = 1.2  # nodes per h^2 of area (gmsh's Frontal-Delaunay, measured: 1.18)
_NO_SIZE = 1e22  # gmsh's "no size given"


class _Sizes:
    """A gmsh mesh-size callback that keeps every size at or above `floor` and records the
    sizes the file asks for (`requested(lc)`, at the points gmsh asks about). While gmsh
    meshes, Ctrl-C is only noted (`on_sigint`; a KeyboardInterrupt raised inside the callback
    would be swallowed by ctypes, which then hands gmsh a size of 0): the callback answers
    with the largest size so gmsh ends at once, and `raise_if_interrupted()` raises it after."""

    def __init__(self, floor: float, requested) -> None:
        self.floor, self.requested = floor, requested
        self.xy: list[tuple[float, float]] = []
        self.size: list[float] = []
        self.dim: list[int] = []
        self.clamped = False
        self.interrupted = False

    def __call__(self, dim, tag, x, y, z, lc):
        try:
            if self.interrupted:
                return _NO_SIZE  # finish as fast as possible: the mesh is thrown away
            want = self.requested(lc)
            self.xy.append((x, y))
            self.size.append(want)
            self.dim.append(dim)
            if lc < self.floor:
                self.clamped = True
                return self.floor
            return lc
        except KeyboardInterrupt:
            self.interrupted = True
            return _NO_SIZE

    def on_sigint(self, signum, frame) -> None:
        self.interrupted = True

    def raise_if_interrupted(self) -> None:
        if self.interrupted:
            raise KeyboardInterrupt


def _generate(gmsh, path: Path, sizes: _Sizes) -> None:
    # Python's own Ctrl-C handler (the main thread's default) is replaced while gmsh runs
    noted = (
        threading.current_thread() is threading.main_thread()
        and signal.getsignal(signal.SIGINT) is signal.default_int_handler
    )
    if noted:
        signal.signal(signal.SIGINT, sizes.on_sigint)
    gmsh.model.mesh.setSizeCallback(sizes)
    try:
        gmsh.model.mesh.generate(2)
    except Exception as exc:  # noqa: BLE001 - e.g. an unclosed curve loop
        sizes.raise_if_interrupted()
        raise UserInputError(
            f"{path.name}: gmsh cannot mesh it ({' '.join(str(exc).split())[:200]}); "
            "check that every curve loop is closed"
        ) from None
    finally:
        gmsh.model.mesh.removeSizeCallback()
        if noted:
            signal.signal(signal.SIGINT, signal.default_int_handler)
    sizes.raise_if_interrupted()


def _too_many(path: Path, h: float | None, nodes: float, smallest: float) -> UserInputError:
    if h is not None and smallest >= h * (1 - 1e-9):  # h, not the file, sets the sizes
        what = f"mesh size h={h:g} gives"
        fix = "choose a larger h"
    else:
        what = f"its mesh sizes (down to {smallest:.3g}) give"
        fix = "give larger sizes (e.g. lc) in the file" + (", or a larger h" if h else "")
    return UserInputError(
        f"{path.name}: {what} about {nodes:,.0f} nodes, more than {MAX_NODES:,}; {fix}"
    )


def _mesh_geo(gmsh, path: Path, h: float | None, box: tuple[float, float]) -> None:
    """Mesh the open `.geo` within `MAX_NODES`: first a coarse trial mesh (sizes kept above
    a floor that bounds it to about `TRIAL_NODES`) over which the node count of the sizes the
    file asks for (its points' and fields' sizes, `Mesh.MeshSize*` options, `h`) is
    integrated; refused when that is over the cap. The mesh itself is then made with a floor
    at a quarter of the cap's size, so no file can make gmsh run for hours."""
    opt = gmsh.option
    if h is not None:
        opt.setNumber("Mesh.MeshSizeMax", float(h))
    factor = opt.getNumber("Mesh.MeshSizeFactor")
    lo, hi = opt.getNumber("Mesh.MeshSizeMin"), opt.getNumber("Mesh.MeshSizeMax")
    dx, dy = box
    area, diag = dx * dy, float(np.hypot(dx, dy))
    if not (area > 0 and factor > 0):  # a flat model: gmsh makes no triangles (refused after)
        gmsh.model.mesh.generate(2)
        return

    def requested(lc: float) -> float:  # the size gmsh makes of `lc` (no size: the model's)
        return factor * min(max(min(lc, diag), lo), hi)

    trial = _Sizes(np.sqrt(NODES_PER_AREA * area / TRIAL_NODES) / factor, requested)
    opt.setNumber("Mesh.MeshSizeMax", _NO_SIZE)  # the trial ignores h: it is coarse
    _generate(gmsh, path, trial)
    opt.setNumber("Mesh.MeshSizeMax", hi)
    _, coords, _ = gmsh.model.mesh.getNodes()
    etypes, _, enodes = gmsh.model.mesh.getElements(2)
    if trial.size and 2 in list(etypes):
        from scipy.spatial import cKDTree

        tags, _, _ = gmsh.model.mesh.getNodes()
        pos = np.empty(int(tags.max()) + 1, dtype=np.int64)
        pos[tags.astype(np.int64)] = np.arange(len(tags))
        p = coords.reshape(-1, 3)[:, :2][pos[enodes[list(etypes).index(2)].astype(np.int64)]]
        p = p.reshape(-1, 3, 2)
        cell_area = 0.5 * np.abs(_cross(p[:, 0], p[:, 1], p[:, 2]))
        want, xy, dim = np.asarray(trial.size), np.asarray(trial.xy), np.asarray(trial.dim)
        centre = p.mean(axis=1)
        size = np.full(len(p), min(diag, hi) * factor)
        # inside, gmsh takes the sizes asked for there and (by default) extends the
        # boundary's into the surface: the nearest boundary point's size stands for that
        extend = opt.getNumber("Mesh.MeshSizeExtendFromBoundary") != 0
        for mine in (dim == 2, dim < 2 if extend else None):
            if mine is not None and mine.any():
                _, k = cKDTree(xy[mine]).query(centre)
                size = np.minimum(size, want[mine][k])
        nodes = NODES_PER_AREA * float(np.sum(cell_area / size**2))
        if nodes > MAX_NODES:
            raise _too_many(path, h, nodes, float(size.min()))
        area = float(cell_area.sum())
    gmsh.model.mesh.clear()
    final = _Sizes(np.sqrt(NODES_PER_AREA * area / (4 * MAX_NODES)) / factor, requested)
    _generate(gmsh, path, final)
    if final.clamped:  # the trial missed sizes finer than it resolves
        n = len(gmsh.model.mesh.getNodes()[0])
        raise _too_many(path, h, max(n, 4 * MAX_NODES), float(min(final.size)))


def _read_gmsh(path: Path, h: float | None) -> MeshData:
    gmsh = _gmsh_session()
    try:
        try:
            gmsh.open(str(path))
        except Exception as exc:  # noqa: BLE001 - gmsh raises bare Exceptions
            raise UserInputError(
                f"{path.name}: gmsh cannot read it ({' '.join(str(exc).split())[:200]})"
            ) from None
        x0, y0, z0, x1, y1, z1 = gmsh.model.getBoundingBox(-1, -1)
        extent = max(x1 - x0, y1 - y0, z1 - z0, 0.0)
        if np.isfinite(extent) and extent > 0 and z1 - z0 > 1e-9 * extent:
            raise UserInputError(
                f"{path.name}: the geometry is not flat in the x-y plane (z runs from {z0:g} to "
                f"{z1:g}); a scenario is 2-D: draw it at z = 0, with x and y as its coordinates"
            )
        if path.suffix.lower() == ".geo":
            _mesh_geo(gmsh, path, h, (max(x1 - x0, 0.0), max(y1 - y0, 0.0)))
        names = {}
        for dim, tag in gmsh.model.getPhysicalGroups(1):
            names[tag] = gmsh.model.getPhysicalName(dim, tag) or f"unnamed_{tag}"
        etypes, _, _ = gmsh.model.mesh.getElements(2)
        if 2 not in list(etypes):
            raise UserInputError(
                f"{path.name}: no first-order triangles in the mesh (a 2-D mesh of 3-node "
                "triangles is needed; with physical groups, add one for the surface)"
            )
        if any(t != 2 for t in etypes):
            raise UserInputError(f"{path.name}: only 3-node triangles are supported")
        try:
            points, tris, groups = _extract(gmsh, names)
        except CurveOffMesh as exc:
            raise UserInputError(
                f"{path.name}: physical group {exc.group!r} holds curve {exc.curve}, which "
                "bounds no meshed surface; a group may only hold curves of the domain's "
                "boundary (drop the curve from the group, or add it to a surface)"
            ) from None
        except ValueError:
            raise UserInputError(
                f"{path.name}: a physical curve group holds no 2-node line elements"
            ) from None
    finally:
        gmsh.finalize()
    p = points[tris]
    cross = _cross(p[:, 0], p[:, 1], p[:, 2])
    span = float(np.max(points.max(0) - points.min(0)))
    flat = np.abs(cross) <= 1e-12 * span**2
    if flat.any():
        at = p[np.flatnonzero(flat)[0]].mean(0).round(6).tolist()
        raise UserInputError(
            f"{path.name}: {int(flat.sum())} of its {len(tris)} triangles have zero area in "
            f"the x-y plane (one at {at}); a scenario is 2-D: draw the domain in the x-y plane"
        )
    hh = h if h is not None else _median_edge(points, tris)
    return MeshData(points, tris, groups, {"kind": "user", "h": float(hh), "groups_in_hash": True})


def _median_edge(points: np.ndarray, tris: np.ndarray) -> float:
    p = points[tris]
    return float(np.median(np.linalg.norm(p - np.roll(p, 1, axis=1), axis=-1)))


def file_digest_of(files: list[Path], h: float | None) -> str:
    """Digest of a gmsh file's bytes and those of the files it includes or merges, `h` and
    the mesher and gmsh versions."""
    try:
        import gmsh

        gv = gmsh.__version__
    except ImportError:  # pragma: no cover
        gv = "none"
    d = hashlib.sha256(Path(files[0]).read_bytes())
    for f in files[1:]:  # a file alone keeps the digest it had before includes were hashed
        d.update(hashlib.sha256(Path(f).read_bytes()).digest())
    d.update(json.dumps({"h": h, "v": [MESHER_VERSION, USER_MESHER_VERSION], "g": gv}).encode())
    return d.hexdigest()[:16]


def read_gmsh_file(path: str | Path, h: float | None = None) -> tuple[MeshData, str]:
    """Mesh of a `.geo` (meshed, `h` overriding its sizes if given) or `.msh` file (read
    as is) and its cache digest; the file is first checked as the program it is
    (`gmsh_script.check_gmsh_file`: no shell commands, no files written, no reads outside its
    folder), then its physical groups (`check_groups`)."""
    path = Path(path)
    files = check_gmsh_file(path)  # before gmsh, or a mesh cached for it, is used
    digest = file_digest_of(files, h)
    mesh = read_cached_mesh(_cache_path(digest), {})
    if mesh is not None:
        mesh.params.update({"kind": "user", "h": _median_edge(mesh.points, mesh.triangles)})
        mesh.params["groups_in_hash"] = True
        if h is not None:
            mesh.params["h"] = float(h)
    else:
        mesh = _read_gmsh(path, h)
    check_groups(mesh, path.name)
    return mesh, digest
