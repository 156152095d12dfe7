"""Datasets of solved instances as xarray/netCDF (readable without this package).

Schema: dims `sample`, `node`, `cell`, `vertex` (3), `component` (2), `source` (5, NaN
padded) and, for the hallway, `outlet` (6); coords `x (node)`, `y (node)`; variables
`triangles (cell, vertex)`, `boundary (node)`, `f`, `u (sample, node)`,
`velocity (sample, node, component)`, `source_xy (sample, source, component)`,
`source_amplitude (sample, source)`, `n_sources (sample)`, and `theta (sample)` (circle) or
`open_outlets (sample, outlet)` (hallway). Attributes: scenario, Pe, mesh parameters and
hash, seed, package version.

Determinism: sample i is drawn from `SeedSequence(seed).spawn(n)[i]`, so the dataset depends
on the seed only, not on the number of worker processes.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import xarray as xr

from .. import __version__
from ..errors import UserInputError
from ..paths import atomic_write
from ..scenarios import get_scenario

MAX_SOURCES = 5

# one scenario per (name, kwargs) and process: its mesh, matrices and flow caches are built
# once per worker, not once per chunk
_SCENARIOS: dict[tuple, object] = {}


def _scenario(name: str, kwargs: dict):
    key = (name, tuple(sorted(kwargs.items())))
    if key not in _SCENARIOS:
        _SCENARIOS[key] = get_scenario(name, **kwargs)
    return _SCENARIOS[key]


def _sample_chunk(args: tuple) -> list[dict]:
    scenario_name, scenario_kwargs, seeds = args
    scenario = _scenario(scenario_name, scenario_kwargs)
    out = []
    for s in seeds:
        inst = scenario.sample(np.random.default_rng(s))
        out.append(
            {
                "f": inst.f,
                "u": inst.u,
                "velocity": inst.velocity,
                "source_xy": inst.source_xy,
                "amplitudes": inst.amplitudes,
                "flow": inst.flow.params,
            }
        )
    return out


def generate(
    scenario: str = "circle",
    n: int = 16,
    seed: int = 0,
    workers: int = 1,
    progress: bool = False,
    **scenario_kwargs,
) -> xr.Dataset:
    """Solve `n` instances of `scenario` and return them as an `xarray.Dataset`."""
    if not isinstance(n, int | np.integer) or n <= 0:
        raise UserInputError(f"number of samples must be a positive integer, got {n!r}")
    if workers < 1:
        raise UserInputError(f"workers must be >= 1, got {workers}")
    sc = _scenario(scenario, scenario_kwargs)
    seeds = np.random.SeedSequence(seed).spawn(n)
    chunk = max(1, min(64, n // (4 * workers) or 1))
    jobs = [(scenario, scenario_kwargs, seeds[i : i + chunk]) for i in range(0, n, chunk)]
    from tqdm.auto import tqdm

    bar = tqdm(total=n, desc=f"generate {scenario}", unit="inst", disable=not progress)
    rows: list[dict] = []
    if workers == 1:
        for job in jobs:
            rows.extend(_sample_chunk(job))
            bar.update(len(job[2]))
    else:
        with ProcessPoolExecutor(workers) as pool:
            for res in pool.map(_sample_chunk, jobs):
                rows.extend(res)
                bar.update(len(res))
    bar.close()
    return to_dataset(sc, rows, seed)


def to_dataset(sc, rows: list[dict], seed: int) -> xr.Dataset:
    domain = sc.domain
    n = len(rows)
    xy = np.full((n, MAX_SOURCES, 2), np.nan)
    amp = np.full((n, MAX_SOURCES), np.nan)
    ns = np.zeros(n, dtype=np.int32)
    for i, r in enumerate(rows):
        k = len(r["source_xy"])
        xy[i, :k], amp[i, :k], ns[i] = r["source_xy"], r["amplitudes"], k
    data = {
        "triangles": (("cell", "vertex"), domain.triangles.astype(np.int32)),
        "boundary": (("node",), domain.boundary),
        "weights": (("node",), domain.weights),
        "f": (("sample", "node"), np.stack([r["f"] for r in rows])),
        "u": (("sample", "node"), np.stack([r["u"] for r in rows])),
        "velocity": (("sample", "node", "component"), np.stack([r["velocity"] for r in rows])),
        "source_xy": (("sample", "source", "component"), xy),
        "source_amplitude": (("sample", "source"), amp),
        "n_sources": (("sample",), ns),
    }
    if sc.flow_param == "theta":
        data["theta"] = (("sample",), np.array([r["flow"]["theta"] for r in rows]))
    else:
        data["open_outlets"] = (
            ("sample", "outlet"),
            np.stack([np.asarray(r["flow"]["open_outlets"], dtype=bool) for r in rows]),
        )
    attrs = {k: (v if not isinstance(v, bool) else int(v)) for k, v in sc.describe().items()}
    attrs.update({"seed": int(seed), "package_version": __version__, "schema_version": 1})
    ds = xr.Dataset(
        data,
        coords={
            "x": (("node",), domain.points[:, 0]),
            "y": (("node",), domain.points[:, 1]),
            "component": ["x", "y"],
        },
        attrs=attrs,
    )
    ds["f"].attrs["description"] = "nodal source density (sum of weights * f = 1)"
    ds["u"].attrs["description"] = (
        "nodal P1 solution of -(1/Pe) Lap u + v.grad u = f, u = 0 on the boundary"
    )
    ds["weights"].attrs["description"] = "lumped P1 mass (node weights)"
    return ds


def write_dataset(ds: xr.Dataset, path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Write atomically; refuse an existing path unless `overwrite`."""
    path = Path(path)
    if path.suffix != ".nc":
        raise UserInputError(f"dataset path must end in .nc, got {str(path)!r}")
    if path.exists() and not overwrite:
        raise UserInputError(f"{path} exists; pass --overwrite to replace it")
    # zlib level 1: sample-sized fields compress ~2-3x at little cost (velocity is mostly smooth)
    enc = {v: {"zlib": True, "complevel": 1} for v in ("f", "u", "velocity") if v in ds}
    atomic_write(path, lambda tmp: ds.to_netcdf(tmp, engine="netcdf4", encoding=enc))
    return path


def load_dataset(path: str | os.PathLike) -> xr.Dataset:
    path = Path(path)
    if not path.exists():
        raise UserInputError(f"dataset {path} does not exist")
    try:
        ds = xr.load_dataset(path)
    except Exception as exc:  # noqa: BLE001
        raise UserInputError(f"{path} is not a readable netCDF dataset ({exc})") from None
    missing = {"f", "u", "triangles", "velocity"} - set(ds.variables)
    if missing:
        raise UserInputError(
            f"{path} is not an infotaxis-bench dataset (missing {sorted(missing)})"
        )
    return ds
