"""A gmsh `.geo` meshed within the node cap (`_mesh_geo`): a coarse trial mesh estimates the
node count of the sizes the file asks for, refused over `user_mesh.MAX_NODES`; the mesh itself
is made with a size floor (`_Sizes`, gmsh's mesh-size callback, which also notes Ctrl-C while
gmsh runs and ends the meshing after `MAX_MESH_SECONDS`), so no file can make gmsh run for
hours. What the size callback cannot bound is refused: explicit node counts (`Transfinite`,
`Layers`, `Recombine`: `gmsh_script.py`), and mesh options beyond `MESH_OPTION_LIMITS`
(checked once gmsh has read the file, so a value computed in the file counts too)."""

from __future__ import annotations

import signal
import threading
import time
from pathlib import Path

import numpy as np

from ..errors import UserInputError
from .polygons import _cross
from .user_mesh import MAX_NODES

TRIAL_NODES = 4000  # the coarse trial mesh a .geo's node count is estimated from
NODES_PER_AREA = 1.2  # nodes per h^2 of area (gmsh's Frontal-Delaunay, measured: 1.18)
_NO_SIZE = 1e22  # gmsh's "no size given"
MAX_MESH_SECONDS = 60.0  # one meshing (the trial, then the mesh) ends after this
#: mesh options a `.geo` may set -> (the largest value allowed, what it does): the others that
#: add work or change the element kind are held to their defaults
MESH_OPTION_LIMITS = {
    "Mesh.Smoothing": (100, "smoothing passes"),
    "Mesh.RecombineAll": (0, "recombination into quadrangles (a scenario needs triangles)"),
    "Mesh.ElementOrder": (1, "element order (a scenario needs 3-node triangles)"),
    "Mesh.SubdivisionAlgorithm": (0, "subdivision (quadrangles, or 4x the nodes per pass)"),
    "Mesh.RefineSteps": (10, "refinement steps"),
    "Mesh.MeshSizeFromCurvature": (1000, "mesh points per 2 pi of curvature"),
}


def check_mesh_options(gmsh, path: Path) -> None:
    """Refuse (one line) a `.geo` that set a mesh option beyond `MESH_OPTION_LIMITS`."""
    for name, (most, what) in MESH_OPTION_LIMITS.items():
        try:
            value = gmsh.option.getNumber(name)
        except Exception:  # noqa: BLE001 - an option this gmsh version does not have
            continue
        if not value <= most:  # NaN too
            raise UserInputError(
                f"{path.name}: {name} = {value:g} ({what}); at most {most:g} is allowed, "
                "since the node cap cannot bound it"
            )


class _Sizes:
    """A gmsh mesh-size callback that keeps every size at or above `floor` and records the
    sizes the file asks for (`requested(lc)`, at the points gmsh asks about). While gmsh
    meshes, Ctrl-C is only noted (`on_sigint`; a KeyboardInterrupt raised inside the callback
    would be swallowed by ctypes, which then hands gmsh a size of 0): the callback answers
    with the largest size so gmsh ends at once, and `raise_if_interrupted()` raises it after."""

    def __init__(self, floor: float, requested, seconds: float | None = None) -> None:
        self.floor, self.requested = floor, requested
        self.deadline = time.monotonic() + (MAX_MESH_SECONDS if seconds is None else seconds)
        self.timed_out = False
        self.xy: list[tuple[float, float]] = []
        self.size: list[float] = []
        self.dim: list[int] = []
        self.clamped = False
        self.interrupted = False

    def __call__(self, dim, tag, x, y, z, lc):
        try:
            if self.interrupted or self.timed_out:
                return _NO_SIZE  # finish as fast as possible: the mesh is thrown away
            if time.monotonic() > self.deadline:
                self.timed_out = True
                return _NO_SIZE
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

    def raise_if_interrupted(self, path: Path | None = None) -> None:
        if self.interrupted:
            raise KeyboardInterrupt
        if self.timed_out:
            name = path.name if path is not None else "the file"
            raise UserInputError(
                f"{name}: meshing took more than {MAX_MESH_SECONDS:g} s and was stopped; give "
                "larger mesh sizes (a point's lc, Mesh.MeshSizeMax or --h)"
            )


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
        sizes.raise_if_interrupted(path)
        raise UserInputError(
            f"{path.name}: gmsh cannot mesh it ({' '.join(str(exc).split())[:200]}); "
            "check that every curve loop is closed"
        ) from None
    finally:
        gmsh.model.mesh.removeSizeCallback()
        if noted:
            signal.signal(signal.SIGINT, signal.default_int_handler)
    sizes.raise_if_interrupted(path)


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
    check_mesh_options(gmsh, path)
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
