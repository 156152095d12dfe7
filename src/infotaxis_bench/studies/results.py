"""Study results as an `xarray.Dataset` (written as netCDF by `Study.run(out=...)`).

Dimensions
    arm        compared variants, 0..A-1 (`ds.swap_dims(arm="label").sel(label=...)`)
    trial      random instances, 0..N-1 (trial i is seeded by `SeedSequence(seed).spawn(N)[i]`)
    iteration  0..K; iteration 0 is the measurement at the initial positions
    robot      0..R-1
    xy         2 (coordinate: "x", "y")
    node       mesh nodes (coordinates `x (node)`, `y (node)`)
    cell, vertex  mesh triangles (3 vertices)
    source     5, the true source centres, NaN-padded
    lag        0..K: lag j means the measurements made at iteration K - j
    point      0..15, the points of a stored path

Variables
    w2 (arm, trial, iteration)            W2 (not squared, exact emd2) between the posterior-mean
                                          source estimate clipped at 0 and the true source, after
                                          the measurements of that iteration; for distributed
                                          arms the mean of `w2_robot` over robots
    w2_robot (arm, trial, iteration, robot)  each robot's own W2 (distributed arms; NaN otherwise)
    knowledge (arm, trial, robot, lag)    fraction of the team's measurements of iteration K - lag
                                          that have reached each robot at the final iteration
                                          (distributed arms; NaN otherwise)
    position (arm, trial, iteration, robot, xy)  where each robot measured
    measurement (arm, trial, iteration, robot)   the noisy readings (NaN for a failed robot)
    wall_time (arm, trial, iteration)     seconds spent on that iteration (utility, move, sense,
                                          share, posterior)
    converged (arm, trial, iteration)     all Newton solves of the posterior converged (True for
                                          posteriors that report nothing)
    source_estimate (arm, trial, node)    final posterior-mean source (not clipped; the team
                                          mean of the robots' estimates for distributed arms)
    utility (arm, trial, node)            the last utility field computed (the one that drove the
                                          last move; team mean for distributed arms; NaN if K = 0)
    travel (arm, trial, iteration, robot)  the distance each robot drove to where it measured at
                                          that iteration, along its path inside Omega (0 at
                                          iteration 0; NaN: no path, a disconnected mesh)
    path (arm, trial, iteration, robot, point, xy)  that path as a polyline from the previous
                                          position to the new one, NaN-padded (iteration 0: the
                                          start alone; a path of more than 16 points keeps its
                                          first 15 and its end)
    true_source (trial, node), true_field (trial, node)  the instance's f and u
    source_xy (trial, source, xy)         true source centres
    triangles (cell, vertex)              the mesh

Coordinates on `arm` (non-dimension): label, acquisition, posterior, surrogate, controller.

Attributes: study (name), study_type = "active_sensing", config (the study as JSON;
`Study.from_config(ds.attrs["config"])` rebuilds it), config_hash (hash of what trials depend
on), package_version, git_commit (when the package runs from a git checkout), seed, scenario,
mesh_hash, error_metric = "W2 (not squared), exact emd2", schema_version, data_checksum
(`v2:` + 16 hex digits: of every data variable but `wall_time`, which differs between
otherwise identical runs, of every coordinate — arm labels, node coordinates — and of every
other attribute; `verify_checksum` tells a file damaged or edited after it was written, and
every reader of a results file calls it. Files written before coordinates and attributes were
covered carry 16 bare hex digits, checked on their data variables alone).

Iteration-0 measurements are identical across arms of a trial (common random numbers).
"""

from __future__ import annotations

import functools
import hashlib
import json
import re
import subprocess
from pathlib import Path

import numpy as np
import xarray as xr

from .. import __version__
from ..errors import UserInputError
from .spec import MAX_TRUE_SOURCES, SCHEMA_VERSION, Study

STUDY_TYPE = "active_sensing"
ERROR_METRIC = "W2 (not squared), exact emd2"

# variable -> dims after (arm, trial); the trial arrays of `trial.run_trial` in this order
ARM_VARIABLES: dict[str, tuple[str, ...]] = {
    "w2": ("iteration",),
    "w2_robot": ("iteration", "robot"),
    "knowledge": ("robot", "lag"),
    "position": ("iteration", "robot", "xy"),
    "measurement": ("iteration", "robot"),
    "wall_time": ("iteration",),
    "converged": ("iteration",),
    "source_estimate": ("node",),
    "utility": ("node",),
    "travel": ("iteration", "robot"),
    "path": ("iteration", "robot", "point", "xy"),
}
PATH_POINTS = 16  # = trial.PATH_POINTS
TRIAL_VARIABLES: dict[str, tuple[str, ...]] = {
    "true_source": ("node",),
    "true_field": ("node",),
    "source_xy": ("source", "xy"),
}
TRIAL_KEYS = (*ARM_VARIABLES, *TRIAL_VARIABLES)


def trial_shapes(study: Study, n_nodes: int) -> dict[str, tuple[int, ...]]:
    """The shape of each of one trial's arrays (`run_trial` output) for `study` on a mesh of
    `n_nodes` nodes: what a stored part must hold."""
    K1 = study.n_iterations + 1
    sizes = {"iteration": K1, "lag": K1, "robot": study.n_robots, "xy": 2, "node": n_nodes}
    sizes["source"] = MAX_TRUE_SOURCES
    sizes["point"] = PATH_POINTS
    out = {k: (len(study.arms), *(sizes[d] for d in dims)) for k, dims in ARM_VARIABLES.items()}
    out.update({k: tuple(sizes[d] for d in dims) for k, dims in TRIAL_VARIABLES.items()})
    return out


@functools.lru_cache(maxsize=1)
def git_commit() -> str | None:
    """The commit of the checkout this package runs from, or None."""
    try:
        res = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    sha = res.stdout.strip()
    return sha if res.returncode == 0 and len(sha) == 40 else None


def error_metric(study: Study) -> str:
    """The `error_metric` attribute: the paper's W2, or W2 with the study's ground cost."""
    ground = study.metric_config.get("ground", "euclidean")
    return ERROR_METRIC if ground == "euclidean" else f"{ERROR_METRIC}, {ground} ground cost"


def build_dataset(study: Study, domain, trials: list[dict[str, np.ndarray]]) -> xr.Dataset:
    """Stack per-trial arrays (`trial.run_trial` output, in trial order) into the dataset."""
    K1 = study.n_iterations + 1
    data = {}
    for key, dims in ARM_VARIABLES.items():
        data[key] = (("arm", "trial", *dims), np.stack([t[key] for t in trials], axis=1))
    for key, dims in TRIAL_VARIABLES.items():
        data[key] = (("trial", *dims), np.stack([t[key] for t in trials]))
    data["triangles"] = (("cell", "vertex"), np.asarray(domain.triangles, dtype=np.int32))
    arms = study.arms
    coords = {
        "arm": np.arange(len(arms)),
        "label": ("arm", [a.label for a in arms]),
        "acquisition": ("arm", [a.acquisition for a in arms]),
        "posterior": ("arm", [a.posterior for a in arms]),
        "surrogate": ("arm", [a.surrogate for a in arms]),
        "controller": ("arm", [a.controller for a in arms]),
        "trial": np.arange(len(trials)),
        "iteration": np.arange(K1),
        "robot": np.arange(study.n_robots),
        "lag": np.arange(K1),
        "point": np.arange(PATH_POINTS),
        "xy": ["x", "y"],
        "x": ("node", np.asarray(domain.points[:, 0], dtype=float)),
        "y": ("node", np.asarray(domain.points[:, 1], dtype=float)),
    }
    attrs = {
        "study": study.name,
        "study_type": STUDY_TYPE,
        "config": study.to_json(),
        "config_hash": study.trial_hash(),
        "package_version": __version__,
        "seed": int(study.seed),
        "scenario": study.scenario,
        "mesh_hash": str(domain.hash),
        "error_metric": error_metric(study),
        "schema_version": SCHEMA_VERSION,
    }
    commit = git_commit()
    if commit:
        attrs["git_commit"] = commit
    ds = xr.Dataset(data, coords=coords, attrs=attrs)
    ds.attrs["data_checksum"] = data_checksum(ds)
    return ds


CHECKSUM_SKIPS = ("wall_time",)  # timings differ between runs that are otherwise identical
CHECKSUM_VERSION = 2
# checksum version -> what it covers (files keep the version they were written with)
CHECKSUM_COVERS = {
    1: "every data variable but wall_time",
    2: "every data variable but wall_time, every coordinate and every attribute",
}


def _canonical(a: np.ndarray) -> tuple[str, bytes]:
    """`(dtype tag, bytes)` of an array as a netCDF round trip gives it back: NaNs as one bit
    pattern, booleans as bytes, strings (fixed-width, object or bytes) as their text."""
    if a.dtype.kind in "USO":
        text = [v.decode() if isinstance(v, bytes) else str(v) for v in a.ravel().tolist()]
        return "str", json.dumps(text).encode()
    if a.dtype.kind == "f":
        a = np.where(np.isnan(a), np.nan, a).astype(a.dtype, copy=False)
    elif a.dtype.kind == "b":
        a = a.astype(np.uint8)
    return a.dtype.str, np.ascontiguousarray(a).tobytes()


def _attr_value(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    return v


def data_checksum(ds: xr.Dataset, version: int = CHECKSUM_VERSION) -> str:
    """The checksum a results file carries in `data_checksum`: SHA-256 (first 16 hex digits)
    over what `CHECKSUM_COVERS[version]` says (name, dimensions, dtype, shape and values of
    each array; the attributes but `data_checksum` itself as sorted JSON). Version 2 is
    written as `v2:` + digits; version 1 (files written before coordinates and attributes were
    covered) as the bare digits."""
    if version not in CHECKSUM_COVERS:
        raise ValueError(f"unknown checksum version {version}")
    h = hashlib.sha256()
    arrays = [("", name) for name in sorted(ds.data_vars)]
    if version >= 2:
        arrays += [("coord ", name) for name in sorted(map(str, ds.coords))]
    for kind, name in arrays:
        if name in CHECKSUM_SKIPS:
            continue
        var = ds[name]
        tag, blob = _canonical(np.asarray(var.values))
        dims = f":{','.join(map(str, var.dims))}" if version >= 2 else ""
        h.update(f"{kind}{name}{dims}:{tag}:{var.shape};".encode())
        h.update(blob)
    if version == 1:
        return h.hexdigest()[:16]
    attrs = {str(k): _attr_value(v) for k, v in ds.attrs.items() if k != "data_checksum"}
    h.update(json.dumps(attrs, sort_keys=True, default=str).encode())
    return f"v{version}:{h.hexdigest()[:16]}"


def _checksum_version(stored) -> int | None:
    """The version of a stored checksum (`v2:` + 16 hex digits, or 16 bare digits: 1)."""
    text = str(stored)
    m = re.fullmatch(r"(?:v(\d+):)?([0-9a-f]{16})", text)
    if m is None:
        return None
    return int(m.group(1)) if m.group(1) else 1


def verify_checksum(ds: xr.Dataset, path, fix: str = "re-run the study") -> None:
    """Refuse a results file whose content no longer matches the checksum written with it
    (one line; `fix` says what to do). A file of checksum version 1 is checked on what it
    covers, its data variables; a file without a checksum (written before checksums) is
    accepted."""
    stored = ds.attrs.get("data_checksum")
    if stored is None:
        return
    version = _checksum_version(stored)
    if version not in CHECKSUM_COVERS:
        raise UserInputError(
            f"{path}: its data_checksum {stored!r} is not one this version of infotaxis_bench "
            f"knows (versions {', '.join(map(str, CHECKSUM_COVERS))}); {fix}"
        )
    if data_checksum(ds, version) != stored:
        raise UserInputError(
            f"{path}: its data do not match the checksum written with them (data_checksum "
            f"{stored}, over {CHECKSUM_COVERS[version]}): the file was damaged, or edited, "
            f"after it was written; {fix}"
        )


def trial_arrays(ds: xr.Dataset, trial: int) -> dict[str, np.ndarray]:
    """Trial `trial`'s arrays as `run_trial` returned them (the inverse of `build_dataset`)."""
    missing = [key for key in ARM_VARIABLES if key not in ds]
    if missing:
        raise UserInputError(
            f"the stored results lack {', '.join(missing)} (written before travel was "
            "recorded), so their trials cannot be reused; pass --overwrite to run them again"
        )
    out = {key: np.asarray(ds[key].values[:, trial]) for key in ARM_VARIABLES}
    out.update({key: np.asarray(ds[key].values[trial]) for key in TRIAL_VARIABLES})
    return out


def final_error(ds: xr.Dataset) -> xr.DataArray:
    """W2 at the last iteration, `(arm, trial)`."""
    return ds["w2"].isel(iteration=-1)
