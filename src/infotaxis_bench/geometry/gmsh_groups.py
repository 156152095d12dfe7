"""The physical groups of a user's gmsh mesh checked (`check_groups`): the curve groups name
the boundary's parts `wall`, `inlet_*` and `outlet_*`, lie on the boundary, and cover each
boundary edge exactly once."""

from __future__ import annotations

import numpy as np

from ..errors import UserInputError
from .mesh import MeshData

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
