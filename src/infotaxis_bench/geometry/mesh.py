"""Meshing with gmsh's Python API, cached on disk by a hash of the parameters.

Two geometries (the paper's two scenarios):

* `circle`: the unit disk; one boundary group `wall`.
* `hallway`: "hallway with rooms" (coordinates in `HALLWAY_POLYGON`, picture in
  `docs/hallway.png`): a 6 x 4 corridor network with two intersections, two rooms reached
  through doorways, two inlets and six outlets, corridors 1 wide.

A mesh is returned as `MeshData(points (n,2), triangles (c,3) CCW, edge_groups)` where
`edge_groups[name]` is a `(e, 2)` array of boundary edges (node pairs) with that tag.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import dataclass, field

import numpy as np

from ..errors import UserInputError
from ..paths import cache_dir, load_checked_npz, save_checked_npz

MESHER_VERSION = 1  # bump when the meshing code changes what it produces

# Hallway outer boundary, counter-clockwise; each segment i runs from vertex i to i+1 and
# carries the tag in HALLWAY_TAGS (unlisted segments are walls).
HALLWAY_POLYGON: tuple[tuple[float, float], ...] = (
    (0.0, 1.5),
    (1.5, 1.5),
    (1.5, 0.0),
    (2.5, 0.0),
    (2.5, 1.5),
    (3.5, 1.5),
    (3.5, 0.0),
    (4.5, 0.0),
    (4.5, 1.5),
    (5.1, 1.5),
    (5.1, 1.3),
    (4.7, 1.3),
    (4.7, 0.0),
    (6.0, 0.0),
    (6.0, 0.3),
    (6.0, 0.8),
    (6.0, 1.3),
    (5.5, 1.3),
    (5.5, 1.5),
    (6.0, 1.5),
    (6.0, 2.5),
    (4.5, 2.5),
    (4.5, 4.0),
    (3.5, 4.0),
    (3.5, 2.5),
    (2.5, 2.5),
    (2.5, 4.0),
    (1.5, 4.0),
    (1.5, 2.5),
    (0.9, 2.5),
    (0.9, 2.7),
    (1.3, 2.7),
    (1.3, 4.0),
    (0.0, 4.0),
    (0.0, 3.7),
    (0.0, 3.2),
    (0.0, 2.7),
    (0.5, 2.7),
    (0.5, 2.5),
    (0.0, 2.5),
)
HALLWAY_TAGS: dict[int, str] = {
    2: "inlet_0",  # bottom of the west vertical corridor, (1.5,0)-(2.5,0)
    39: "inlet_1",  # west end of the main corridor, (0,2.5)-(0,1.5)
    6: "outlet_0",  # bottom of the east vertical corridor
    14: "outlet_1",  # window of the south-east room, (6,0.3)-(6,0.8)
    19: "outlet_2",  # east end of the main corridor
    22: "outlet_3",  # top of the east vertical corridor
    26: "outlet_4",  # top of the west vertical corridor
    34: "outlet_5",  # window of the north-west room, (0,3.7)-(0,3.2)
}
HALLWAY_INLETS = ("inlet_0", "inlet_1")
HALLWAY_OUTLETS = tuple(f"outlet_{i}" for i in range(6))

DEFAULT_H = {"circle": 0.055, "hallway": 0.11}
H_RANGE = {"circle": (0.01, 0.5), "hallway": (0.02, 1.0)}


@dataclass
class MeshData:
    points: np.ndarray
    triangles: np.ndarray
    edge_groups: dict[str, np.ndarray] = field(default_factory=dict)
    params: dict = field(default_factory=dict)

    @property
    def hash(self) -> str:
        """Content hash of the mesh (node coordinates and triangles, rounded to 1e-12; for a
        user geometry also its boundary groups): two meshes with the same hash are the same
        mesh, whatever gmsh version made them."""
        if "_content_hash" not in self.__dict__:
            h = hashlib.sha256()
            h.update(np.ascontiguousarray(np.round(self.points, 12)).tobytes())
            h.update(np.ascontiguousarray(self.triangles, dtype=np.int64).tobytes())
            if self.params.get("groups_in_hash"):  # user geometries: the boundary tags too
                for name in sorted(self.edge_groups):
                    h.update(name.encode())
                    h.update(np.ascontiguousarray(self.edge_groups[name], dtype=np.int64))
            self.__dict__["_content_hash"] = h.hexdigest()[:16]
        return self.__dict__["_content_hash"]


def mesh_hash(params: dict) -> str:
    """Hash of the meshing parameters and the gmsh version (names the cache file)."""
    try:
        import gmsh

        gv = gmsh.__version__
    except ImportError:  # pragma: no cover
        gv = "none"
    blob = json.dumps({**params, "mesher": MESHER_VERSION, "gmsh": gv}, sort_keys=True).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def _check_h(kind: str, h: float) -> float:
    lo, hi = H_RANGE[kind]
    if not np.isfinite(h) or h <= 0:
        raise UserInputError(f"mesh size h must be a positive number, got {h!r}")
    if not lo <= h <= hi:
        raise UserInputError(
            f"mesh size h={h} is outside the sensible range [{lo}, {hi}] for the {kind} "
            "geometry (too fine takes hours, too coarse cannot resolve the sources)"
        )
    return float(h)


def _gmsh_session():
    import gmsh

    # interruptible=False: gmsh would otherwise reset SIGINT to the default action, and Ctrl-C
    # while meshing would kill the process without the CLI's `interrupted` line; with Python's
    # handler kept, the KeyboardInterrupt is raised when the gmsh call returns
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.option.setNumber("General.NumThreads", 1)
    gmsh.option.setNumber("Mesh.RandomSeed", 1)
    gmsh.option.setNumber("Mesh.Algorithm", 6)  # Frontal-Delaunay: good quality, deterministic
    return gmsh


def mesh_surface(gmsh, surf: int, h: float, names: dict[int, str]):
    """Tag surface `surf` as the domain, mesh it with cells of size at most `h` and extract
    `(points, triangles, edge_groups)` of the tagged curve groups `names`."""
    gmsh.model.addPhysicalGroup(2, [surf], 2, name="domain")
    gmsh.option.setNumber("Mesh.MeshSizeMax", h)
    gmsh.model.mesh.generate(2)
    return _extract(gmsh, names)


class CurveOffMesh(ValueError):
    """A physical curve group holds a curve whose nodes are not nodes of the triangles."""

    def __init__(self, group: str, curve: int) -> None:
        super().__init__(group, curve)
        self.group, self.curve = group, curve


def _extract(gmsh, group_names: dict[int, str]) -> tuple[np.ndarray, np.ndarray, dict]:
    """Nodes, CCW triangles and tagged boundary edges of the current gmsh model."""
    tags, coords, _ = gmsh.model.mesh.getNodes()
    coords = coords.reshape(-1, 3)[:, :2]
    etypes, _, enodes = gmsh.model.mesh.getElements(2)
    tri_nodes = enodes[list(etypes).index(2)].reshape(-1, 3)
    used = np.unique(tri_nodes)
    index = {int(t): i for i, t in enumerate(used)}
    lookup = np.vectorize(index.__getitem__)
    order = np.argsort(tags)
    pos = order[np.searchsorted(tags[order], used)]
    points = coords[pos]
    tris = lookup(tri_nodes)
    p = points[tris]
    det = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (
        p[:, 2, 0] - p[:, 0, 0]
    )
    tris[det < 0] = tris[det < 0][:, [0, 2, 1]]
    groups: dict[str, list] = {}
    for phys_tag, name in group_names.items():
        edges = []
        for curve in gmsh.model.getEntitiesForPhysicalGroup(1, phys_tag):
            et, _, en = gmsh.model.mesh.getElements(1, curve)
            e = en[list(et).index(1)].reshape(-1, 2)
            if not np.isin(e, used).all():  # a curve that bounds no meshed surface
                raise CurveOffMesh(name, int(curve))
            edges.append(e)
        groups[name] = lookup(np.concatenate(edges)).astype(np.int64)
    return points, tris.astype(np.int64), groups


def _build_circle(h: float) -> MeshData:
    gmsh = _gmsh_session()
    try:
        gmsh.model.add("circle")
        gmsh.model.occ.addDisk(0.0, 0.0, 0.0, 1.0, 1.0)
        gmsh.model.occ.synchronize()
        curves = [c for _, c in gmsh.model.getEntities(1)]
        gmsh.model.addPhysicalGroup(1, curves, 1, name="wall")
        gmsh.model.addPhysicalGroup(2, [1], 2, name="domain")
        gmsh.option.setNumber("Mesh.MeshSizeMin", h)
        gmsh.option.setNumber("Mesh.MeshSizeMax", h)
        gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
        gmsh.model.mesh.generate(2)
        points, tris, groups = _extract(gmsh, {1: "wall"})
    finally:
        gmsh.finalize()
    return MeshData(points, tris, groups, {"kind": "circle", "h": h})


def _build_hallway(h: float) -> MeshData:
    gmsh = _gmsh_session()
    try:
        gmsh.model.add("hallway")
        geo = gmsh.model.geo
        pts = [geo.addPoint(x, y, 0.0, h) for x, y in HALLWAY_POLYGON]
        nseg = len(pts)
        lines = [geo.addLine(pts[i], pts[(i + 1) % nseg]) for i in range(nseg)]
        loop = geo.addCurveLoop(lines)
        surf = geo.addPlaneSurface([loop])
        geo.synchronize()
        names = {}
        wall = [lines[i] for i in range(nseg) if i not in HALLWAY_TAGS]
        gmsh.model.addPhysicalGroup(1, wall, 1, name="wall")
        names[1] = "wall"
        for k, (seg, name) in enumerate(sorted(HALLWAY_TAGS.items(), key=lambda t: t[1])):
            gmsh.model.addPhysicalGroup(1, [lines[seg]], 10 + k, name=name)
            names[10 + k] = name
        points, tris, groups = mesh_surface(gmsh, surf, h, names)
    finally:
        gmsh.finalize()
    return MeshData(points, tris, groups, {"kind": "hallway", "h": h})


_BUILDERS = {"circle": _build_circle, "hallway": _build_hallway}


def _valid(mesh: MeshData) -> bool:
    p, t = mesh.points, mesh.triangles
    return (
        p.ndim == 2
        and p.shape[1] == 2
        and t.ndim == 2
        and t.shape[1] == 3
        and len(t) > 0
        and t.min() >= 0
        and t.max() < len(p)
        and np.all(np.isfinite(p))
        and all(
            e.ndim == 2 and e.shape[1] == 2 and e.max() < len(p) for e in mesh.edge_groups.values()
        )
    )


def load_mesh(kind: str, h: float | None = None, *, use_cache: bool = True) -> MeshData:
    """Mesh of geometry `kind` with mesh size `h` (default `DEFAULT_H[kind]`), from the cache.

    A corrupt cache file is rebuilt with a warning.
    """
    if kind not in _BUILDERS:
        from ..errors import unknown_name

        raise unknown_name("geometry", kind, list(_BUILDERS))
    h = _check_h(kind, DEFAULT_H[kind] if h is None else float(h))
    params = {"kind": kind, "h": h}
    path = cache_dir("meshes") / f"{kind}-{mesh_hash(params)}.npz"
    mesh = read_cached_mesh(path, params) if use_cache else None
    if mesh is None:
        mesh = _BUILDERS[kind](h)
        if use_cache:
            write_cached_mesh(path, mesh)
    return mesh


def read_cached_mesh(path, params: dict) -> MeshData | None:
    """The mesh stored at `path` with `params`, or None if there is none; a corrupt file
    (unreadable, content that does not match the checksum stored with it, or arrays that do
    not form a mesh) warns and gives None, to be rebuilt."""
    if not path.exists():
        return None
    try:
        z = load_checked_npz(path)
        groups = {k[6:]: z[k] for k in z if k.startswith("group_")}
        mesh = MeshData(z["points"], z["triangles"], groups, params)
        if _valid(mesh):
            return mesh
        raise ValueError("inconsistent arrays")
    except Exception as exc:  # noqa: BLE001 - any unreadable cache is rebuilt
        warnings.warn(f"mesh cache {path} is corrupt ({exc}); rebuilding it", stacklevel=3)
        return None


def write_cached_mesh(path, mesh: MeshData) -> None:
    """Store `mesh` at `path` atomically (points, triangles and one array per edge group),
    with the checksum of that content (`paths.save_checked_npz`)."""
    arrays = {"points": mesh.points, "triangles": mesh.triangles}
    arrays.update({f"group_{k}": v for k, v in mesh.edge_groups.items()})
    save_checked_npz(path, arrays)
