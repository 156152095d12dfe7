"""Hallway with rooms: Stokes flow from two inlets to a random non-empty set of six outlets.

Geometry: `geometry.mesh.HALLWAY_POLYGON` (about 6 x 4 length units, corridors 1 wide; picture
in `docs/hallway.png`). Each instance opens a subset of the outlets `outlet_0..outlet_5`,
uniform over the 63 non-empty subsets; the flow is Taylor-Hood Stokes flow (parabolic inflow
on `inlet_0` and `inlet_1`, do-nothing on open outlets, no-slip on walls and closed outlets),
scaled to unit mean speed over Omega, stored as the nodal P1 field of its vertex values.

Each combination is solved once per mesh and cached in memory (per process) and on disk under
`paths.cache_dir("flows")`, keyed by the mesh hash and the outlet set; a corrupt cache file is
rebuilt with a warning. The LU factorisation of each combination's advection-diffusion
system is cached in memory as well, so an instance costs two triangular solves.
"""

from __future__ import annotations

import numpy as np

from ..geometry.mesh import HALLWAY_INLETS, HALLWAY_OUTLETS
from ..paths import cache_dir
from ..physics.advection_diffusion import Factorization
from .base import SCENARIOS, Flow, Scenario
from .flows import checked_mask, code_mask, is_cached, outlet_key, outlet_velocity

FLOW_VERSION = 1  # bump when the flow computation changes what it produces
N_OUTLETS = len(HALLWAY_OUTLETS)
N_COMBINATIONS = 2**N_OUTLETS - 1


def outlet_mask(code: int) -> np.ndarray:
    """Outlet set number `code` in 1..63 as a bool mask `(6,)` (bit i opens `outlet_i`)."""
    return code_mask(code, N_OUTLETS)


def _as_mask(open_outlets) -> np.ndarray:
    return checked_mask(open_outlets, N_OUTLETS)


@SCENARIOS.register("hallway")
class Hallway(Scenario):
    """The paper's complex geometry: flow parameter `open_outlets (6,) bool`."""

    name = "hallway"
    flow_param = "open_outlets"
    default_width = 0.15  # 0.025 of the 6-unit length

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        # LU of the advection-diffusion system of each cached flow (at most 63, ~0.5 MB each)
        self._factors: dict[str, Factorization] = {}

    # ---- flows ------------------------------------------------------------------------------
    def _cache_path(self, mask: np.ndarray):
        return (
            cache_dir("flows")
            / f"hallway-{self.domain.hash}-{outlet_key(mask)}-v{FLOW_VERSION}.npz"
        )

    def velocity(self, open_outlets) -> np.ndarray:
        """Nodal P1 velocity `(n, 2)` (read-only, unit mean speed) for an outlet mask `(6,)`."""
        mask = _as_mask(open_outlets)
        return outlet_velocity(
            self.domain, HALLWAY_INLETS, HALLWAY_OUTLETS, mask, self._cache_path(mask)
        )

    def flow(self, open_outlets) -> Flow:
        mask = _as_mask(open_outlets).copy()
        return Flow({"open_outlets": mask}, self.velocity(mask))

    def sample_flow(self, rng: np.random.Generator) -> Flow:
        """Uniform over the 63 non-empty outlet subsets."""
        return self.flow(outlet_mask(int(rng.integers(1, N_COMBINATIONS + 1))))

    def flow_hypotheses(self) -> list[Flow]:
        """All 63 outlet combinations, in the order of `outlet_mask(1..63)`."""
        return [self.flow(outlet_mask(code)) for code in range(1, N_COMBINATIONS + 1)]

    # ---- solve ------------------------------------------------------------------------------
    def solve(self, f: np.ndarray, flow: Flow) -> np.ndarray:
        """Advection-diffusion solution `(n,)` (or `(b, n)`); the system of each of the 63
        cached flows is assembled and factorised once, any other velocity on the fly."""
        mask = flow.params.get("open_outlets")
        if mask is None or not is_cached(self.domain, _as_mask(mask), flow.velocity):
            return self.solver.solve(f, flow.velocity)
        key = outlet_key(mask)
        fac = self._factors.get(key)
        if fac is None:
            fac = self._factors[key] = self.solver.factorize(flow.velocity)
        return fac.solve(f)
