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

from pathlib import Path

import numpy as np

from ..errors import UserInputError
from ..geometry import Domain
from ..geometry.floor_plan import polygon_mesh
from ..geometry.gmsh_file import read_gmsh_file
from ..geometry.user_mesh import store_mesh
from ..paths import cache_dir
from .base import Flow, Instance, Scenario, check_source_scale
from .flows import checked_mask, code_mask, is_cached, outlet_key, outlet_velocity
from .sources import gaussian_sources
from .user_spec import (  # noqa: F401 - the scenario file's reader, importable from here too
    DEFAULTS,
    FAMILIES,
    SUFFIXES,
    Spec,
    is_scenario_file,
    read_spec,
    resolve_scenario_path,
    scenario_digest,
)
from .velocity_file import natural_order, read_velocity

MAX_OUTLETS = 6  # 63 outlet sets, as the hallway: each is one Stokes solve
FLOW_VERSION = 1  # bump when a flow computation changes what it produces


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
        self.inlet_names = sorted((g for g in names if g.startswith("inlet_")), key=natural_order)
        self.outlet_names = sorted((g for g in names if g.startswith("outlet_")), key=natural_order)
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
