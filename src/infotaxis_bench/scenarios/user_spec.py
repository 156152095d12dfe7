"""The TOML floor plan of a user's scenario: its tables, their checks and its digest.

`read_spec(path)` reads a `.toml` plan (or wraps a gmsh `.geo` / `.msh` file given directly)
into a `Spec`; every number, pair, segment and polygon is checked with a one-line error naming
the table and key. `scenario_digest` hashes the file and everything it references. The format
is in `docs/own-geometry.md`; the scenario built from a spec is `scenarios.user.UserScenario`.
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
from ..geometry.floor_plan import PolygonGeometry, check_polygon_geometry
from ..geometry.gmsh_script import check_gmsh_file
from ..geometry.polygons import as_polygon, check_simple, segments
from ..paths import file_digest
from .base import check_amplitudes

SUFFIXES = (".toml", ".geo", ".msh")
FAMILIES = ("constant", "stokes", "file")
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
