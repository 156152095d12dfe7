"""The Stokes flows of outlet sets, solved once per mesh and cached (the hallway's and a floor
plan's `stokes` family).

A flow is the Taylor-Hood Stokes velocity from the named inlets to the open outlets
(`physics/stokes.py`), scaled to unit mean speed, as its nodal P1 field. `outlet_velocity`
keeps each in memory (per process) and on disk at the path its scenario names, keyed there by
the mesh's content hash and the outlet set, with a checksum of what it holds; a cache file
that does not match its checksum or its name, or fails the checks, is rebuilt with a warning. The arrays are read-only, so a scenario can tell
a cached flow from any other velocity by identity (`is_cached`) and reuse its factorisation.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ..errors import UserInputError
from ..paths import load_checked_npz, save_checked_npz
from ..physics.stokes import mean_speed

# process-wide memory cache: (mesh hash, outlet key) -> read-only velocity (n, 2)
_FLOWS: dict[tuple[str, str], np.ndarray] = {}


def code_mask(code: int, k: int) -> np.ndarray:
    """Outlet set number `code` in 1..2^k - 1 as a bool mask `(k,)` (bit i opens outlet i)."""
    if not 1 <= int(code) <= 2**k - 1:
        raise UserInputError(f"outlet combination must be in 1..{2**k - 1}, got {code}")
    return (int(code) >> np.arange(k)) & 1 == 1


def checked_mask(open_outlets, k: int) -> np.ndarray:
    """`open_outlets` as a bool mask `(k,)` with at least one outlet open (else a
    `UserInputError` saying what was wrong)."""
    m = np.asarray(open_outlets)
    if m.dtype != bool or m.shape != (k,):
        raise UserInputError(
            f"open_outlets must be a bool array of shape ({k},), got {m.dtype} {m.shape}"
        )
    if not m.any():
        raise UserInputError("at least one outlet must be open (the inflow needs a way out)")
    return m


def outlet_key(mask: np.ndarray) -> str:
    """`"101001"`: the outlet set as a string of bits, outlet 0 first."""
    return "".join("1" if b else "0" for b in mask)


def _read(path: Path, domain, mask: np.ndarray) -> np.ndarray | None:
    if not path.exists():
        return None
    try:
        z = load_checked_npz(path)  # the content the file claims, or a ValueError
        v = np.array(z["velocity"], dtype=float)
        stored_hash, stored_mask = str(z["mesh_hash"]), np.asarray(z["open_outlets"])
        problems = []
        if v.shape != (domain.n, 2) or not np.all(np.isfinite(v)):
            problems.append(f"velocity of shape {v.shape} (expected ({domain.n}, 2), finite)")
        elif abs(mean_speed(domain.weights, v) - 1.0) > 1e-8:
            problems.append("velocity not at unit mean speed")
        if stored_hash != domain.hash or not np.array_equal(stored_mask, mask):
            problems.append("mesh hash or outlet set does not match the file name")
        if problems:
            raise ValueError("; ".join(problems))
        return v
    except Exception as exc:  # noqa: BLE001 - any unreadable cache file is rebuilt
        warnings.warn(f"flow cache {path} is corrupt ({exc}); rebuilding it", stacklevel=4)
        return None


def outlet_velocity(
    domain, inlets: list[str], outlets: list[str], mask: np.ndarray, path: Path
) -> np.ndarray:
    """The read-only unit-mean-speed velocity `(n, 2)` from `inlets` to the outlets of
    `outlets` that `mask` opens, from memory, from the cache file `path`, or solved (then
    written to `path` atomically)."""
    from ..physics.stokes import stokes_velocity

    key = (domain.hash, outlet_key(mask))
    v = _FLOWS.get(key)
    if v is None:
        v = _read(path, domain, mask)
        if v is None:
            opened = [name for name, is_open in zip(outlets, mask, strict=True) if is_open]
            v = stokes_velocity(domain, inlets, opened)
            arrays = {"velocity": v, "mesh_hash": np.array(domain.hash), "open_outlets": mask}
            save_checked_npz(path, arrays)
        v.setflags(write=False)
        _FLOWS[key] = v
    return v


def is_cached(domain, mask: np.ndarray, velocity: np.ndarray) -> bool:
    """Whether `velocity` is the cached flow of outlet set `mask` on `domain` (by identity)."""
    return velocity is _FLOWS.get((domain.hash, outlet_key(mask)))
