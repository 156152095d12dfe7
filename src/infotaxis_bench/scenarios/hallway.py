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

import warnings

import numpy as np

from ..errors import UserInputError
from ..geometry.mesh import HALLWAY_INLETS, HALLWAY_OUTLETS
from ..paths import atomic_write, cache_dir
from ..physics.advection_diffusion import Factorization
from ..physics.stokes import mean_speed, stokes_velocity
from .base import SCENARIOS, Flow, Scenario

FLOW_VERSION = 1  # bump when the flow computation changes what it produces
N_OUTLETS = len(HALLWAY_OUTLETS)
N_COMBINATIONS = 2**N_OUTLETS - 1

# process-wide memory cache: (mesh hash, outlet key) -> read-only velocity (n, 2)
_FLOWS: dict[tuple[str, str], np.ndarray] = {}


def outlet_mask(code: int) -> np.ndarray:
    """Outlet set number `code` in 1..63 as a bool mask `(6,)` (bit i opens `outlet_i`)."""
    if not 1 <= int(code) <= N_COMBINATIONS:
        raise UserInputError(f"outlet combination must be in 1..{N_COMBINATIONS}, got {code}")
    return (int(code) >> np.arange(N_OUTLETS)) & 1 == 1


def _as_mask(open_outlets) -> np.ndarray:
    m = np.asarray(open_outlets)
    if m.dtype != bool or m.shape != (N_OUTLETS,):
        raise UserInputError(
            f"open_outlets must be a bool array of shape ({N_OUTLETS},), got {m.dtype} {m.shape}"
        )
    if not m.any():
        raise UserInputError("at least one outlet must be open (the inflow needs a way out)")
    return m


def _key(mask: np.ndarray) -> str:
    return "".join("1" if b else "0" for b in mask)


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
        return cache_dir("flows") / f"hallway-{self.domain.hash}-{_key(mask)}-v{FLOW_VERSION}.npz"

    def _read_cache(self, path, mask: np.ndarray) -> np.ndarray | None:
        if not path.exists():
            return None
        try:
            with np.load(path, allow_pickle=False) as z:
                v = np.array(z["velocity"], dtype=float)
                stored_hash, stored_mask = str(z["mesh_hash"]), np.asarray(z["open_outlets"])
            problems = []
            if v.shape != (self.domain.n, 2) or not np.all(np.isfinite(v)):
                problems.append(
                    f"velocity of shape {v.shape} (expected ({self.domain.n}, 2), finite)"
                )
            elif abs(mean_speed(self.domain.weights, v) - 1.0) > 1e-8:
                problems.append("velocity not at unit mean speed")
            if stored_hash != self.domain.hash or not np.array_equal(stored_mask, mask):
                problems.append("mesh hash or outlet set does not match the file name")
            if problems:
                raise ValueError("; ".join(problems))
            return v
        except Exception as exc:  # noqa: BLE001 - any unreadable cache file is rebuilt
            warnings.warn(f"flow cache {path} is corrupt ({exc}); rebuilding it", stacklevel=3)
            return None

    def velocity(self, open_outlets) -> np.ndarray:
        """Nodal P1 velocity `(n, 2)` (read-only, unit mean speed) for an outlet mask `(6,)`."""
        mask = _as_mask(open_outlets)
        key = (self.domain.hash, _key(mask))
        v = _FLOWS.get(key)
        if v is None:
            path = self._cache_path(mask)
            v = self._read_cache(path, mask)
            if v is None:
                v = stokes_velocity(
                    self.domain,
                    HALLWAY_INLETS,
                    [name for name, is_open in zip(HALLWAY_OUTLETS, mask, strict=True) if is_open],
                )
                arrays = {
                    "velocity": v,
                    "mesh_hash": np.array(self.domain.hash),
                    "open_outlets": mask,
                }

                def write(tmp: str) -> None:
                    with open(tmp, "wb") as fh:
                        np.savez(fh, **arrays)

                atomic_write(path, write)
            v.setflags(write=False)
            _FLOWS[key] = v
        return v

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
        key = None if mask is None else _key(_as_mask(mask))
        if key is None or flow.velocity is not _FLOWS.get((self.domain.hash, key)):
            return self.solver.solve(f, flow.velocity)
        fac = self._factors.get(key)
        if fac is None:
            fac = self._factors[key] = self.solver.factorize(flow.velocity)
        return fac.solve(f)
