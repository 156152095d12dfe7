"""What every user mesh shares, whether from a floor plan (`floor_plan.py`) or a gmsh file
(`gmsh_file.py`): the node cap, the user mesher's version, and the cache.

`MeshData.params` of a user mesh holds `kind = "user"`, `h` and `groups_in_hash = True`, so
the mesh's content hash covers its boundary tags too (two files with the same polygon but
another door tagged give different hashes: flow caches, datasets and checkpoints of one are
refused for the other). Cached under `paths.cache_dir("meshes")`, keyed by a digest of the
geometry (or of the file's bytes) and the gmsh version; `store_mesh` is called by the scenario
only after all its checks passed, so nothing is cached for a bad file.
"""

from __future__ import annotations

import warnings
from pathlib import Path

from ..paths import cache_dir
from .mesh import MeshData, read_cached_mesh, write_cached_mesh

USER_MESHER_VERSION = 1  # bump when the user meshing changes what it produces
MAX_NODES = 200_000  # estimated from area / h^2; beyond it meshing and the solvers take hours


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
