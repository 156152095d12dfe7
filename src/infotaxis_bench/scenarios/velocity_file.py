"""A velocity field read from a file on a user's mesh (the `file` flow family).

netCDF with `vx`, `vy` on `node`, or VTU point or cell data `velocity`; the file's points are
matched to the mesh nodes, cell data is projected to P1 by lumped L2 projection, and the field
is scaled to unit mean speed, its relative divergence reported (`scenarios.user`).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import UserInputError
from ..geometry import Domain

SPEED_RANGE = (1e-100, 1e100)  # largest velocity component of a velocity file


def natural_order(name: str):
    """Sort key of group names: `outlet_2` before `outlet_10`."""
    m = re.search(r"(\d+)$", name)
    return (name[: m.start()] if m else name, int(m.group(1)) if m else -1, name)


# ---- velocity files -----------------------------------------------------------------------------
def _match_nodes(points: np.ndarray, domain: Domain, source: str) -> np.ndarray:
    """Index `(n,)` of each domain node among the file's points (refused on any mismatch)."""
    from scipy.spatial import cKDTree

    if len(points) != domain.n:
        raise UserInputError(
            f"velocity file {source} is for another mesh: {len(points)} points, the scenario's "
            f"mesh has {domain.n} nodes"
        )
    tol = 1e-8 * domain.diameter
    dist, idx = cKDTree(points).query(domain.points)
    if dist.max() > tol or len(np.unique(idx)) != domain.n:
        raise UserInputError(
            f"velocity file {source} is for another mesh: its points differ from the scenario's "
            f"nodes by up to {dist.max():.3g} (tolerance {tol:.1g})"
        )
    return idx


def read_velocity(path: Path, domain: Domain) -> tuple[np.ndarray, dict]:
    """Nodal P1 velocity `(n, 2)` at unit mean speed from a file, and a report (divergence)."""
    from ..physics.stokes import mean_speed

    suffix = path.suffix.lower()
    if suffix in (".nc", ".nc4", ".netcdf"):
        import xarray as xr

        try:
            ds = xr.load_dataset(path)
        except Exception as exc:  # noqa: BLE001 - any unreadable file
            raise UserInputError(
                f"velocity file {path.name} is not readable netCDF ({exc})"
            ) from None
        need = {"x", "y", "vx", "vy"}
        if not need <= set(ds.variables):
            raise UserInputError(
                f"velocity file {path.name} needs variables x, y, vx, vy on one dim 'node'; "
                f"found {', '.join(sorted(map(str, ds.variables)))}"
            )
        pts = np.column_stack([ds["x"].values, ds["y"].values]).astype(float)
        vel = np.column_stack([ds["vx"].values, ds["vy"].values]).astype(float)
        how = "point data"
    elif suffix == ".vtu":
        import meshio

        try:
            m = meshio.read(path)
        except Exception as exc:  # noqa: BLE001
            raise UserInputError(f"velocity file {path.name} is not readable VTU ({exc})") from None
        pts = np.asarray(m.points, dtype=float)[:, :2]
        if "velocity" in m.point_data:
            vel = np.asarray(m.point_data["velocity"], dtype=float)[:, :2]
            how = "point data"
        elif "velocity" in m.cell_data:
            tri = [i for i, c in enumerate(m.cells) if c.type == "triangle"]
            if not tri:
                raise UserInputError(f"velocity file {path.name}: cell data needs triangles")
            cells = m.cells[tri[0]].data
            vc = np.asarray(m.cell_data["velocity"][tri[0]], dtype=float)[:, :2]
            idx = _match_nodes(pts, domain, path.name)
            inv = np.empty(len(idx), dtype=np.int64)
            inv[idx] = np.arange(len(idx))
            cells = inv[cells]  # file point -> domain node
            mine = np.sort(domain.triangles, 1)
            theirs = np.sort(cells, 1)
            if len(theirs) != len(mine) or not np.array_equal(
                np.unique(mine, axis=0), np.unique(theirs, axis=0)
            ):
                raise UserInputError(
                    f"velocity file {path.name} is for another mesh: its triangles differ"
                )
            order = np.lexsort(theirs.T[::-1])
            vc = vc[order][np.argsort(np.lexsort(mine.T[::-1]))]
            area = domain.space.geometry.detJ / 2  # lumped L2 projection of P0 onto P1
            w = np.bincount(domain.triangles.ravel(), np.repeat(area, 3), domain.n)
            vel = (
                np.stack(
                    [
                        np.bincount(
                            domain.triangles.ravel(), np.repeat(area * vc[:, d], 3), domain.n
                        )
                        for d in range(2)
                    ],
                    1,
                )
                / w[:, None]
            )
            pts = domain.points
            how = "cell data, projected to P1"
        else:
            raise UserInputError(f"velocity file {path.name}: no point or cell data 'velocity'")
    else:
        raise UserInputError(f"velocity file {path.name}: expected .nc or .vtu")
    if pts is not domain.points:
        vel = vel[_match_nodes(pts, domain, path.name)]
    if vel.shape != (domain.n, 2) or not np.all(np.isfinite(vel)):
        raise UserInputError(f"velocity file {path.name}: velocity must be finite, shape (n, 2)")
    peak = float(np.abs(vel).max(initial=0.0))
    if peak == 0:
        raise UserInputError(f"velocity file {path.name}: the velocity is zero everywhere")
    if not SPEED_RANGE[0] <= peak <= SPEED_RANGE[1]:  # |v| would overflow or lose its digits
        raise UserInputError(
            f"velocity file {path.name}: velocity components up to {peak:.3g} are outside "
            f"{SPEED_RANGE[0]:g}..{SPEED_RANGE[1]:g}; give the field in units near 1 (it is "
            "scaled to unit mean speed)"
        )
    speed = mean_speed(domain.weights, vel)
    vel = vel / speed
    g = domain.space.grad[:, 0]  # (c, 3, 2) P1 gradients
    vt = vel[domain.triangles]  # (c, 3, 2)
    div = np.einsum("cad,cad->c", g, vt)
    gradn = np.einsum("cai,caj->cij", vt, g)
    area = domain.space.geometry.detJ / 2
    # ||div v|| / (||grad v|| + ||v|| / diameter): the second term keeps a constant field's
    # round-off from reading as divergence
    scale = np.sqrt(area @ np.sum(gradn**2, (1, 2))) + np.sqrt(
        domain.weights @ np.sum(vel**2, 1)
    ) / max(domain.diameter, 1e-300)
    rel = float(np.sqrt(area @ div**2) / scale)
    return vel, {"source": how, "scaled_by": 1.0 / speed, "relative_divergence": rel}
