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
    true_source (trial, node), true_field (trial, node)  the instance's f and u
    source_xy (trial, source, xy)         true source centres
    triangles (cell, vertex)              the mesh

Coordinates on `arm` (non-dimension): label, acquisition, posterior, surrogate, controller.

Attributes: study (name), study_type = "active_sensing", config (the study as JSON;
`Study.from_config(ds.attrs["config"])` rebuilds it), config_hash (hash of what trials depend
on), package_version, git_commit (when the package runs from a git checkout), seed, scenario,
mesh_hash, error_metric = "W2 (not squared), exact emd2", schema_version, data_checksum (of every
data variable but `wall_time`, which differs between otherwise identical runs:
`verify_checksum` tells a file damaged after it was written).

Iteration-0 measurements are identical across arms of a trial (common random numbers).
"""

from __future__ import annotations

import functools
import hashlib
import subprocess
from pathlib import Path

import numpy as np
import xarray as xr

from .. import __version__
from ..errors import UserInputError
from .spec import SCHEMA_VERSION, Study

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
}
TRIAL_VARIABLES: dict[str, tuple[str, ...]] = {
    "true_source": ("node",),
    "true_field": ("node",),
    "source_xy": ("source", "xy"),
}
TRIAL_KEYS = (*ARM_VARIABLES, *TRIAL_VARIABLES)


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
        "error_metric": ERROR_METRIC,
        "schema_version": SCHEMA_VERSION,
    }
    commit = git_commit()
    if commit:
        attrs["git_commit"] = commit
    ds = xr.Dataset(data, coords=coords, attrs=attrs)
    ds.attrs["data_checksum"] = data_checksum(ds)
    return ds


CHECKSUM_SKIPS = ("wall_time",)  # timings differ between runs that are otherwise identical


def data_checksum(ds: xr.Dataset) -> str:
    """First 16 hex digits of a SHA-256 over every data variable but `CHECKSUM_SKIPS` (name,
    dtype, shape, values; NaNs counted as one bit pattern, as a netCDF round trip gives)."""
    h = hashlib.sha256()
    for name in sorted(ds.data_vars):
        if name in CHECKSUM_SKIPS:
            continue
        a = np.asarray(ds[name].values)
        if a.dtype.kind == "f":
            a = np.where(np.isnan(a), np.nan, a).astype(a.dtype, copy=False)
        elif a.dtype.kind == "b":
            a = a.astype(np.uint8)
        h.update(f"{name}:{a.dtype.str}:{a.shape};".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def verify_checksum(ds: xr.Dataset, path) -> None:
    """Refuse a results file whose data no longer match the checksum written with them
    (files without one, written before checksums, are accepted)."""
    stored = ds.attrs.get("data_checksum")
    if stored is None:
        return
    if data_checksum(ds) != stored:
        raise UserInputError(
            f"{path}: its data do not match the checksum written with them (data_checksum "
            f"{stored}): the file was damaged, or edited, after it was written; re-run the "
            "study (or delete the attribute of a file you edited on purpose)"
        )


def trial_arrays(ds: xr.Dataset, trial: int) -> dict[str, np.ndarray]:
    """Trial `trial`'s arrays as `run_trial` returned them (the inverse of `build_dataset`)."""
    out = {key: np.asarray(ds[key].values[:, trial]) for key in ARM_VARIABLES}
    out.update({key: np.asarray(ds[key].values[trial]) for key in TRIAL_VARIABLES})
    return out


def final_error(ds: xr.Dataset) -> xr.DataArray:
    """W2 at the last iteration, `(arm, trial)`."""
    return ds["w2"].isel(iteration=-1)
