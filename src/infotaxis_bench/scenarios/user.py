"""A scenario from a user's file: a TOML floor plan, or a gmsh `.geo` / `.msh` with named groups.

`get_scenario("path/to/lab.toml")` builds a `UserScenario`; every command's `--scenario PATH`
and `Study(scenario="PATH")` go through it. The file format is in `docs/own-geometry.md`:

    [geometry]  outer = [[x, y], ...], holes = [[[x, y], ...], ...], h = 0.1
                (or file = "lab.msh": a gmsh mesh or geometry with groups wall/inlet_*/outlet_*)
    [boundary]  inlets = [segment or [[x0, y0], [x1, y1]], ...], outlets = [...]
    [sources]   count = [1, 3], width = 0.15, margin = 0.15, amplitude = [0.5, 1.5],
                region = [[x, y], ...]  (optional: where leaks can be)
    [physics]   pe = 10, sigma = 0.02
    [flow]      family = "constant" | "stokes" | "file", file = "velocity.nc" | "velocity.vtu"

Flow families (the `flow_param` and `flow_hypotheses()` contract of the built-ins):

* `constant`: unit speed at an angle theta ~ U[0, 2 pi) (as the circle; `flow(theta)`).
* `stokes`: Taylor-Hood Stokes flow from every inlet to a non-empty subset of the `k` outlets,
  uniform over the `2^k - 1` subsets (as the hallway): `flow_hypotheses()[code - 1]` opens
  outlet i when bit i of `code` is set, outlets ordered as `outlet_names`. Each subset is
  solved once per mesh and cached in memory and on disk (`paths.cache_dir("flows")`) under
  the mesh's content hash, which covers the boundary tags.
* `file`: one velocity field read from a file on this mesh (netCDF with `vx`, `vy` on `node`,
  or VTU point or cell data `velocity`), projected to P1 (cell data by lumped L2 projection),
  scaled to unit mean speed; its relative divergence `||div v|| / (||grad v|| + ||v|| / d)`
  (L2 norms, `d` the domain's extent) is reported in `flow_report`. The family
  has one member, recorded as `open_outlets = [True]` (the dataset schema of finite families).

Source prior: `n ~ U{min..max}` bumps of width `w`, centres uniform on the admissible set
(inside Omega, at least `margin` from every wall, inside `region` if given), amplitudes
uniform. `admissible_region` is that set as a `models.generative.AdmissibleRegion`.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomllib

from ..config import has_bool
from ..errors import UserInputError
from ..geometry import Domain
from ..geometry.gmsh_script import check_gmsh_file
from ..geometry.user_mesh import (
    PolygonGeometry,
    as_polygon,
    check_polygon_geometry,
    check_simple,
    polygon_mesh,
    read_gmsh_file,
    segments,
    store_mesh,
)
from ..paths import cache_dir, file_digest
from .base import Flow, Instance, Scenario, check_amplitudes, check_source_scale
from .flows import checked_mask, code_mask, is_cached, outlet_key, outlet_velocity
from .sources import gaussian_sources

SUFFIXES = (".toml", ".geo", ".msh")
FAMILIES = ("constant", "stokes", "file")
MAX_OUTLETS = 6  # 63 outlet sets, as the hallway: each is one Stokes solve
FLOW_VERSION = 1  # bump when a flow computation changes what it produces
SPEED_RANGE = (1e-100, 1e100)  # largest velocity component of a velocity file
DEFAULTS = {"pe": 10.0, "sigma": 0.02, "count": (1, 5), "amplitude": (0.5, 1.5)}

# a scenario's label names files in the current folder: no path separators, no control characters
_SAFE_LABEL = re.compile(r"[^/\\\x00-\x1f\x7f]+")

_KEYS = {
    "": {"name", "geometry", "boundary", "sources", "physics", "flow"},
    "geometry": {"outer", "holes", "h", "file"},
    "boundary": {"inlets", "outlets"},
    "sources": {"count", "width", "margin", "amplitude", "region"},
    "physics": {"pe", "sigma"},
    "flow": {"family", "file"},
}


def is_scenario_file(name) -> bool:
    """True for a string or path naming a scenario file (`.toml`, `.geo`, `.msh`)."""
    return isinstance(name, str | Path) and Path(str(name)).suffix.lower() in SUFFIXES


def resolve_scenario_path(name) -> str:
    """The absolute path of a scenario file; a missing file is a `UserInputError`."""
    path = Path(str(name)).expanduser()
    if not path.is_file():
        raise UserInputError(f"scenario file {name} does not exist")
    return str(path.resolve())


# ---- the file -----------------------------------------------------------------------------------
@dataclass
class Spec:
    """A parsed, checked scenario file (no mesh yet)."""

    path: Path
    label: str
    geometry: PolygonGeometry | None  # None for a gmsh file
    mesh_file: Path | None
    h: float | None
    count: tuple[int, int]
    width: float | None
    margin: float | None
    amplitude: tuple[float, float]
    region: np.ndarray | None
    pe: float
    sigma: float
    family: str | None  # None: decided by the groups (stokes with inlets and outlets)
    velocity_file: Path | None
    files: list[Path] = field(default_factory=list)  # every file the scenario reads (includes too)


def _unknown(table: str, got: dict) -> None:
    bad = sorted(set(got) - _KEYS[table])
    if bad:
        where = f"[{table}]" if table else "the top level"
        raise UserInputError(
            f"unknown key(s) {', '.join(bad)} in {where}; known: {', '.join(sorted(_KEYS[table]))}"
        )


def _number(what: str, v, positive: bool = True) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
        raise UserInputError(f"{what} must be a finite number, got {v!r}")
    if positive and not v > 0:
        raise UserInputError(f"{what} must be positive, got {v!r}")
    return float(v)


def _pair(what: str, v, kind=float) -> tuple:
    if not (isinstance(v, list) and len(v) == 2):
        raise UserInputError(f"{what} must be a pair [min, max], got {v!r}")
    if kind is int and not all(isinstance(a, int) and not isinstance(a, bool) for a in v):
        raise UserInputError(f"{what} must be two integers, got {v!r}")
    vals = tuple(kind(_number(what, a, positive=False)) for a in v)
    if vals[0] > vals[1]:
        raise UserInputError(f"{what} must be [min, max] with min <= max, got {v!r}")
    return vals


def _segment_index(what: str, entry, outer: np.ndarray, tol: float) -> int:
    m = len(outer)
    if isinstance(entry, int) and not isinstance(entry, bool):
        if not 0 <= entry < m:
            raise UserInputError(
                f"{what}: segment {entry} does not exist; the outer polygon has segments "
                f"0..{m - 1} (segment j runs from vertex j to vertex j + 1)"
            )
        return entry
    try:
        ends = np.zeros(0) if has_bool(entry) else np.asarray(entry, dtype=float)
    except (TypeError, ValueError):
        ends = np.zeros(0)
    if ends.shape != (2, 2):
        raise UserInputError(
            f"{what}: give a segment index or its endpoints [[x0, y0], [x1, y1]], got {entry!r}"
        )
    seg = segments(outer)
    fwd = np.abs(seg - ends[None]).max(axis=(1, 2)) <= tol
    bwd = np.abs(seg - ends[None, ::-1]).max(axis=(1, 2)) <= tol
    hit = np.flatnonzero(fwd | bwd)
    if len(hit) == 0:
        raise UserInputError(
            f"{what}: no segment of the outer polygon runs from {ends[0].tolist()} to "
            f"{ends[1].tolist()} (a door must be one whole segment: add its ends as vertices)"
        )
    return int(hit[0])


def read_spec(path, h: float | None = None) -> Spec:
    """Parse and check a scenario file (TOML, or a bare `.geo` / `.msh`); no meshing. Errors
    name the file."""
    path = Path(resolve_scenario_path(path))
    try:
        return _read_spec(path, h)
    except UserInputError as exc:
        text = str(exc)
        if text.startswith((f"{path.name}:", f"{path}:")):
            raise
        raise UserInputError(f"{path.name}: {text}") from None


def _read_spec(path: Path, h: float | None) -> Spec:
    suffix = path.suffix.lower()
    if suffix == ".msh" and h is not None:
        raise UserInputError(
            f"{path.name}: a .msh mesh is used as it is; a mesh size h={h:g} would be ignored "
            "(mesh the .geo instead)"
        )
    if suffix in (".geo", ".msh"):
        return Spec(
            path, path.stem, None, path, h, DEFAULTS["count"], None, None,
            DEFAULTS["amplitude"], None, DEFAULTS["pe"], DEFAULTS["sigma"], None, None,
            check_gmsh_file(path),  # a program: refused before gmsh sees it if it does more
        )  # fmt: skip
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise UserInputError(f"not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise UserInputError("not a text file") from None
    _unknown("", raw)
    tables = {}
    for name in ("geometry", "boundary", "sources", "physics", "flow"):
        t = raw.get(name, {})
        if not isinstance(t, dict):
            raise UserInputError(f"[{name}] must be a table")
        _unknown(name, t)
        tables[name] = t
    g, b, s, ph, fl = (tables[k] for k in ("geometry", "boundary", "sources", "physics", "flow"))
    files = [path]
    geometry, mesh_file = None, None
    hh = h if h is not None else g.get("h")
    if hh is not None:
        hh = _number("geometry.h (mesh size)", hh)
    if "file" in g:
        if "outer" in g or "holes" in g or b:
            raise UserInputError(
                "[geometry] file = ... takes the boundary from the mesh file's groups; "
                "drop outer, holes and [boundary]"
            )
        mesh_file = (path.parent / str(g["file"])).resolve()
        if mesh_file.suffix.lower() not in (".geo", ".msh") or not mesh_file.is_file():
            raise UserInputError(f"geometry.file {g['file']} must be an existing .geo or .msh file")
        if mesh_file.suffix.lower() == ".msh" and hh is not None:
            raise UserInputError(
                f"geometry.file {g['file']} is a mesh, used as it is; a mesh size h would be ignored"
            )
        files += check_gmsh_file(mesh_file)  # and every file it includes
    else:
        if "outer" not in g:
            raise UserInputError("[geometry] needs outer = [[x, y], ...] (or file = ...)")
        outer = as_polygon("the outer polygon", g["outer"])
        holes_raw = g.get("holes", [])
        if not isinstance(holes_raw, list):
            raise UserInputError("geometry.holes must be a list of polygons")
        holes = [as_polygon(f"hole {k}", p) for k, p in enumerate(holes_raw)]
        extent = float(np.max(outer.max(0) - outer.min(0)))
        tol = 1e-9 * extent
        tags: dict[int, str] = {}
        for kind in ("inlets", "outlets"):
            entries = b.get(kind, [])
            if not isinstance(entries, list):
                raise UserInputError(f"boundary.{kind} must be a list of segments")
            for k, entry in enumerate(entries):
                name = f"{kind[:-1]}_{k}"
                seg = _segment_index(f"boundary.{kind}[{k}]", entry, outer, tol)
                if seg in tags:
                    raise UserInputError(
                        f"boundary.{kind}[{k}]: segment {seg} is already tagged {tags[seg]}"
                    )
                tags[seg] = name
        geometry = PolygonGeometry(outer, holes, tags, extent / 40 if hh is None else hh)
        geometry.source = path.name
        check_polygon_geometry(geometry)
        hh = geometry.h
    count = _pair("sources.count", s.get("count", list(DEFAULTS["count"])), int)
    if not 1 <= count[0] <= count[1] <= 5:
        raise UserInputError(f"sources.count must be [min, max] within 1..5, got {list(count)}")
    width = None if "width" not in s else _number("sources.width", s["width"])
    margin = None if "margin" not in s else _number("sources.margin", s["margin"], False)
    if margin is not None and margin < 0:
        raise UserInputError(f"sources.margin must be >= 0, got {margin}")
    amplitude = _pair("sources.amplitude", s.get("amplitude", list(DEFAULTS["amplitude"])))
    if not amplitude[0] > 0:
        raise UserInputError(f"sources.amplitude must be positive, got {list(amplitude)}")
    check_amplitudes("sources.amplitude", amplitude)
    region = None
    if "region" in s:
        region = as_polygon("sources.region", s["region"])
        ext = float(np.max(region.max(0) - region.min(0)))
        check_simple("sources.region", region, 1e-9 * ext)
    pe = _number("physics.pe (Peclet number)", ph.get("pe", DEFAULTS["pe"]))
    sigma = _number("physics.sigma", ph.get("sigma", DEFAULTS["sigma"]), False)
    if sigma < 0:
        raise UserInputError(f"physics.sigma must be >= 0, got {sigma}")
    family = fl.get("family")
    if family is not None and family not in FAMILIES:
        raise UserInputError(f"unknown flow family {family!r}; known: {', '.join(FAMILIES)}")
    velocity_file = None
    if family == "file":
        if "file" not in fl:
            raise UserInputError("flow family 'file' needs [flow] file = 'velocity.nc'")
        velocity_file = (path.parent / str(fl["file"])).resolve()
        if not velocity_file.is_file():
            raise UserInputError(f"velocity file {fl['file']} does not exist")
        files.append(velocity_file)
    elif "file" in fl:
        raise UserInputError("[flow] file is only read with family = 'file'")
    if geometry is not None and family in ("stokes", None):
        names = set(geometry.tags.values())
        if family == "stokes" and not any(n.startswith("outlet_") for n in names):
            raise UserInputError("a stokes flow needs at least one outlet ([boundary])")
        if family == "stokes" and not any(n.startswith("inlet_") for n in names):
            raise UserInputError("a stokes flow needs at least one inlet ([boundary])")
    label = raw.get("name", path.stem)
    if not isinstance(label, str) or not label.strip():
        raise UserInputError("name must be a non-empty string")
    if not _SAFE_LABEL.fullmatch(label) or set(label) == {"."}:
        raise UserInputError(
            f"name {label!r} must be a plain label (it names files, e.g. the picture "
            f"NAME-check.png in the current folder): no '/' or '\\', no control characters, "
            "not '.' or '..'"
        )
    return Spec(
        path, label, geometry, mesh_file, hh, count, width, margin, amplitude, region, pe,
        sigma, family, velocity_file, files,
    )  # fmt: skip


def scenario_digest(path) -> str:
    """Content digest of a scenario file and every file it reads (mesh, velocity)."""
    spec_files = [Path(resolve_scenario_path(path))]
    try:
        spec_files = read_spec(path).files
    except UserInputError:
        pass  # a bad file: its bytes alone (it is refused when built)
    h = hashlib.sha256()
    for f in spec_files:
        h.update(file_digest(f).encode())
    return h.hexdigest()[:16]


def _natural(name: str):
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


# ---- the scenario -------------------------------------------------------------------------------
class UserScenario(Scenario):
    """A scenario read from a file (see the module docstring); `name` is its absolute path.

    Keyword arguments override the file: `h`, `pe`, `sigma`, `width`, `max_sources`,
    `amplitude_range`.
    """

    flow_param = "theta"

    def __init__(
        self,
        path,
        h: float | None = None,
        pe: float | None = None,
        sigma: float | None = None,
        max_sources: int | None = None,
        width: float | None = None,
        amplitude_range: tuple[float, float] | None = None,
    ) -> None:
        spec = read_spec(path, h)
        self.spec = spec
        self.name = str(spec.path)
        self.label = spec.label
        self.min_sources = spec.count[0]
        if max_sources is not None and max_sources < self.min_sources:
            raise UserInputError(
                f"max_sources {max_sources} is below the file's minimum count {self.min_sources}"
            )
        super().__init__(
            h=spec.h,
            pe=spec.pe if pe is None else pe,
            sigma=spec.sigma if sigma is None else sigma,
            max_sources=spec.count[1] if max_sources is None else max_sources,
            width=width if width is not None else spec.width,
            amplitude_range=spec.amplitude if amplitude_range is None else amplitude_range,
        )
        self.file_hash = scenario_digest(spec.path)  # of the files as they were read
        self._width_given = width is not None or spec.width is not None
        self._factors: dict[str, object] = {}
        self.validate()

    # ---- geometry and prior ---------------------------------------------------------------------
    def validate(self) -> None:
        """Mesh, then check the prior and the flow family; caches are written only after."""
        spec = self.spec
        if spec.geometry is not None:
            mesh, digest = polygon_mesh(spec.geometry)
        else:
            mesh, digest = read_gmsh_file(spec.mesh_file, spec.h)
        domain = Domain(mesh)
        if not self._width_given:
            self.width = domain.diameter / 40  # the built-ins' width is about 1/40 of extent
        self.margin = self.width if spec.margin is None else spec.margin
        self.check_source_scale(domain)  # before the raster, the flows or any cache
        names = sorted(mesh.edge_groups)
        self.inlet_names = sorted((g for g in names if g.startswith("inlet_")), key=_natural)
        self.outlet_names = sorted((g for g in names if g.startswith("outlet_")), key=_natural)
        family = spec.family
        if family is None:
            family = "stokes" if self.inlet_names and self.outlet_names else "constant"
        if family == "stokes":
            if not self.outlet_names:
                raise UserInputError(f"{spec.path.name}: a stokes flow needs an 'outlet_*' group")
            if not self.inlet_names:
                raise UserInputError(f"{spec.path.name}: a stokes flow needs an 'inlet_*' group")
            if len(self.outlet_names) > MAX_OUTLETS:
                raise UserInputError(
                    f"{spec.path.name}: {len(self.outlet_names)} outlets give "
                    f"{2 ** len(self.outlet_names) - 1} flows; at most {MAX_OUTLETS} outlets"
                )
            for name in self.inlet_names:  # the parabolic inflow needs one straight segment
                e = mesh.edge_groups[name]
                t = mesh.points[e[:, 1]] - mesh.points[e[:, 0]]
                t /= np.linalg.norm(t, axis=1, keepdims=True)
                if np.any(np.abs(t[:, 0] * t[0, 1] - t[:, 1] * t[0, 0]) > 1e-6):
                    raise UserInputError(
                        f"{spec.path.name}: inlet group {name!r} is not one straight segment "
                        "(a Stokes inlet gets a parabolic profile across a straight opening)"
                    )
        self.family = family
        self.flow_param = "theta" if family == "constant" else "open_outlets"
        from .user_region import SourceRegion

        region = SourceRegion(domain, self.width, self.margin, spec.region)
        ok = region.exact(domain.points)
        if not ok.any():
            where = " inside sources.region" if spec.region is not None else ""
            raise UserInputError(
                f"{spec.path.name}: no mesh node is an admissible source centre{where} at "
                f"margin {self.margin:g} from the walls; lower the margin, enlarge the region "
                "or refine h"
            )
        self.admissible_nodes = ok
        self._domain = domain
        self.admissible_region = region
        self.flow_report: dict = {}
        if family == "file":
            v, report = read_velocity(spec.velocity_file, domain)
            v.setflags(write=False)
            self._file_velocity = v
            self.flow_report = report
        store_mesh(mesh, digest)  # every check passed

    def check_source_scale(self, domain: Domain | None = None) -> None:
        """The base check (`scenarios.base.check_source_scale`) with the file's margin, over
        the admissible region's box (the domain's, narrowed to `sources.region`)."""
        d = self._domain if domain is None else domain
        lo, hi = d.points.min(0), d.points.max(0)
        if self.spec.region is not None:
            lo = np.maximum(lo, self.spec.region.min(0))
            hi = np.minimum(hi, self.spec.region.max(0))
        try:
            check_source_scale(
                self.width, self.margin, lo, hi, float(d.mesh.params["h"]),
                ("source width (sources.width)", "sources.margin"),
            )  # fmt: skip
        except UserInputError as exc:
            raise UserInputError(f"{self.spec.path.name}: {exc}") from None

    @property
    def domain(self) -> Domain:
        return self._domain

    @property
    def n_outlets(self) -> int:
        return len(self.outlet_names)

    def sample_source_params(
        self, rng: np.random.Generator, n_sources: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Centres `(k, 2)` uniform on the admissible set (exact rule) and amplitudes `(k,)`."""
        if n_sources is None:
            k = int(rng.integers(self.min_sources, self.max_sources + 1))
        else:
            k = int(n_sources)
            if not 1 <= k <= 5:
                raise UserInputError(f"n_sources must be in 1..5, got {n_sources}")
        region = self.admissible_region
        centres = np.empty((0, 2))
        for _ in range(1000):
            cand = region.lo + (region.hi - region.lo) * rng.random((8 * k, 2))
            centres = np.vstack([centres, cand[region.exact(cand)]])
            if len(centres) >= k:
                break
        else:  # pragma: no cover - validate() found admissible nodes
            raise UserInputError("cannot place sources in the admissible region")
        return centres[:k], rng.uniform(*self.amplitude_range, size=k)

    def sample(self, rng: np.random.Generator, n_sources: int | None = None) -> Instance:
        flow = self.sample_flow(rng)
        xy, amp = self.sample_source_params(rng, n_sources)
        f = gaussian_sources(self.domain, xy, amp, self.width)
        return Instance(self.domain, f, self.solve(f, flow), flow, xy, amp, self.sigma)

    def describe(self) -> dict:
        out = super().describe()
        out.update(
            {
                "scenario_label": self.label,
                "scenario_file_hash": self.file_hash,
                "flow_family": self.family,
                "source_margin": self.margin,
                "min_sources": self.min_sources,
            }
        )
        return out

    # ---- flows ------------------------------------------------------------------------------------
    def flow(self, param) -> Flow:
        """`flow(theta)` (constant family) or `flow(open_outlets (k,) bool)` (stokes)."""
        if self.family == "constant":
            d = (float(np.cos(param)), float(np.sin(param)))
            v = np.broadcast_to(np.asarray(d), (self.domain.n, 2)).copy()
            return Flow({"theta": float(param % (2 * np.pi))}, v, d)
        if self.family == "file":
            return Flow({"open_outlets": np.ones(1, dtype=bool)}, self._file_velocity)
        mask = self._as_mask(param)
        return Flow({"open_outlets": mask.copy()}, self.velocity(mask))

    def outlet_mask(self, code: int) -> np.ndarray:
        """Outlet set `code` in 1..2^k - 1 as a bool mask `(k,)` (bit i opens outlet i)."""
        return code_mask(code, self.n_outlets)

    def _as_mask(self, open_outlets) -> np.ndarray:
        return checked_mask(open_outlets, self.n_outlets)

    def sample_flow(self, rng: np.random.Generator) -> Flow:
        if self.family == "constant":
            return self.flow(rng.uniform(0.0, 2 * np.pi))
        if self.family == "file":
            return self.flow(None)
        return self.flow(self.outlet_mask(int(rng.integers(1, 2**self.n_outlets))))

    def flow_hypotheses(self, n_angles: int = 36) -> list[Flow]:
        """Constant: `n_angles` equispaced angles. Stokes: all `2^k - 1` outlet sets in the
        order of `outlet_mask(1..2^k - 1)`. File: its one flow."""
        if self.family == "constant":
            return [self.flow(t) for t in np.arange(n_angles) * 2 * np.pi / n_angles]
        if self.family == "file":
            return [self.flow(None)]
        return [self.flow(self.outlet_mask(c)) for c in range(1, 2**self.n_outlets)]

    def _cache_path(self, key: str) -> Path:
        return cache_dir("flows") / f"user-{self.domain.hash}-{key}-v{FLOW_VERSION}.npz"

    def velocity(self, open_outlets) -> np.ndarray:
        """Stokes velocity `(n, 2)` (read-only, unit mean speed) for an outlet mask `(k,)`."""
        mask = self._as_mask(open_outlets)
        path = self._cache_path(outlet_key(mask))
        return outlet_velocity(self.domain, self.inlet_names, self.outlet_names, mask, path)

    def solve(self, f: np.ndarray, flow: Flow) -> np.ndarray:
        """As the hallway: one LU per cached flow; other velocities on the fly."""
        if flow.direction is not None:
            return self.solver.solve(f, direction=flow.direction)
        mask = flow.params.get("open_outlets")
        if self.family == "file" and flow.velocity is self._file_velocity:
            key = "file"
        elif self.family == "stokes" and mask is not None:
            m = self._as_mask(mask)
            key = outlet_key(m) if is_cached(self.domain, m, flow.velocity) else None
        else:
            key = None
        if key is None:
            return self.solver.solve(f, flow.velocity)
        fac = self._factors.get(key)
        if fac is None:
            fac = self._factors[key] = self.solver.factorize(flow.velocity)
        return fac.solve(f)


def load_user_scenario(path, **kwargs) -> UserScenario:
    """`UserScenario(path, **kwargs)` (unknown keyword arguments are a `UserInputError`)."""
    known = {"h", "pe", "sigma", "max_sources", "width", "amplitude_range"}
    bad = sorted(set(kwargs) - known)
    if bad:
        raise UserInputError(
            f"unknown scenario option(s) {', '.join(bad)} for {path}; known: {', '.join(sorted(known))}"
        )
    return UserScenario(path, **kwargs)
