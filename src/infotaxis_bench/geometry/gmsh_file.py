"""A user's gmsh file read into a mesh (`read_gmsh_file`): a `.geo` meshed (within the node
cap, `gmsh_sizes.py`), a `.msh` read as is, after the file is checked as the program it is
(`gmsh_script.py`) and before its physical groups are (`gmsh_groups.py`); flat, 2-D, 3-node
triangles only. Its digest (`file_digest_of`) covers the bytes of the file and of every file it
includes or merges, and keys the user-mesh cache."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from ..errors import UserInputError
from .gmsh_groups import check_groups
from .gmsh_script import check_gmsh_file
from .gmsh_sizes import _mesh_geo
from .mesh import (
    MESHER_VERSION,
    CurveOffMesh,
    MeshData,
    _extract,
    _gmsh_session,
    read_cached_mesh,
)
from .polygons import _cross
from .user_mesh import USER_MESHER_VERSION, _cache_path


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
