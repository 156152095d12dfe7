"""A user's floor plan (`PolygonGeometry`): checked and meshed with gmsh.

`PolygonGeometry` is an outer polygon, holes (polygons), the outer boundary's segments tagged
`inlet_i` / `outlet_i` (segment `j` runs from vertex `j` to vertex `j + 1`, the last back to
vertex 0; the closing segment is implied), and a mesh size `h`. Hole segments and untagged
outer segments are the `wall`. `check_polygon_geometry` refuses what gmsh would mesh badly
or silently: fewer than 3 vertices, repeated vertices, zero area, a self-intersecting
polygon, a hole outside the domain or touching its boundary, overlapping holes, a mesh size
too coarse for the domain or one that would give more than `user_mesh.MAX_NODES` nodes.
`polygon_mesh` meshes it (or reads it from the user-mesh cache, keyed by
`PolygonGeometry.digest()`).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field

import numpy as np

from ..errors import UserInputError
from .mesh import MESHER_VERSION, MeshData, _gmsh_session, mesh_surface, read_cached_mesh
from .polygons import _segments_touch, check_simple, points_in_polygon, segments, signed_area
from .user_mesh import MAX_NODES, USER_MESHER_VERSION, _cache_path

_REL_TOL = 1e-9  # relative to the geometry's extent: coincident points, touching segments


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


def polygon_mesh(geo: PolygonGeometry) -> tuple[MeshData, str]:
    """The mesh of a checked floor plan (from the cache when there) and its cache digest."""
    digest = geo.digest()
    params = {"kind": "user", "h": geo.h, "groups_in_hash": True}
    mesh = read_cached_mesh(_cache_path(digest), params)
    return (mesh if mesh is not None else _mesh_polygon(geo)), digest
