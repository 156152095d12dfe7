"""`infotaxis-bench run STUDY.py --out PATH.nc`: run a study defined in a Python file."""

from __future__ import annotations


def add_parser(sub):
    p = sub.add_parser(
        "run",
        help="run a study (a Python file defining `study = Study(...)`) and write its results",
        description=(
            "Run a study file: a Python file that defines `study = Study(...)` or a function "
            "`make_study(trials=None)`. Trials are stored as they finish next to --out "
            "(PATH.nc.parts/); re-running the same command resumes an interrupted study. Nothing "
            "stored is destroyed without --overwrite, and --out is locked while a run writes "
            "it (docs/faults.md)."
        ),
    )
    p.add_argument("study", metavar="STUDY.py", help="the study file (see studies/ for examples)")
    p.add_argument("--out", required=True, help="output path, .nc")
    p.add_argument(
        "--trials", type=int, default=None, help="number of trials (default: the file's)"
    )
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the file's)")
    p.add_argument(
        "--surrogate",
        default=None,
        help="run every arm on this surrogate (with its default posterior), e.g. cnwf",
    )
    p.add_argument(
        "--posterior",
        default=None,
        help="run every arm with this posterior, e.g. smc (on the exact surrogate)",
    )
    p.add_argument(
        "--posterior-config",
        default=None,
        metavar="JSON",
        help="options of that posterior, e.g. '{\"n_particles\": 256}'",
    )
    p.add_argument(
        "--draws",
        default=None,
        metavar="S,T",
        help="posterior draws per update: S source x T field draws (default: the file's)",
    )
    p.add_argument(
        "--arms",
        default=None,
        metavar="LABEL,LABEL",
        help="run only these arms of the file (same trials: seeds are per trial and per label)",
    )
    p.add_argument(
        "--executor",
        choices=("serial", "processes", "dask"),
        default="serial",
        help="where trials run (default serial)",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        help="worker processes for processes/dask (default: all cores)",
    )
    p.add_argument(
        "--address", default=None, help="address of a running dask scheduler (with --executor dask)"
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing output of a different study, or rewrite one that holds more "
        "trials than --trials (without it, such a file is kept and its first trials returned)",
    )
    p.add_argument(
        "--adopt-unsealed",
        action="store_true",
        help="reuse a finished --out that carries no data_checksum (written before checksums); "
        "without it such a file is refused, since its content cannot be checked",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


# Trials, not BLAS threads, are the parallel unit (see studies.runner); set before numpy loads.
_SINGLE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def run(args) -> int:
    import os

    for key, value in _SINGLE_THREAD_ENV.items():
        os.environ.setdefault(key, value)

    from ..studies import load_study
    from .options import draws as parse_draws
    from .options import json_object, labels

    # values were checked by `options.check_options` (--trials, --seed, --workers, ...)
    draws = None if args.draws is None else parse_draws("--draws", args.draws)
    pcfg = None
    if args.posterior_config is not None:
        pcfg = json_object("--posterior-config", args.posterior_config)
    study = load_study(
        args.study,
        trials=args.trials,
        seed=args.seed,
        surrogate=args.surrogate,
        draws=draws,
        posterior=args.posterior,
        posterior_config=pcfg,
        arms=None if args.arms is None else labels("--arms", args.arms),
    )
    ds = study.run(
        executor=args.executor,
        workers=args.workers,
        address=args.address,
        out=args.out,
        progress=not args.quiet,
        overwrite=args.overwrite,
        adopt_unsealed=args.adopt_unsealed,
    )
    if not args.quiet:
        final = ds["w2"].isel(iteration=-1).mean("trial")
        summary = ", ".join(
            f"{lab} {v:.3g}" for lab, v in zip(ds["label"].values, final.values, strict=True)
        )
        held = _holds(args.out)
        what = f"wrote {args.out}:"
        if held is not None and held > ds.sizes["trial"]:  # a finished output, left as is
            what = f"kept {args.out} (it holds {held} trials); the first"
        print(
            f"{what} {ds.sizes['trial']} trials x {ds.sizes['arm']} arms; mean final W2: {summary}"
        )
    return 0


def _holds(path) -> int | None:
    """Trials stored in a finished output (None if unreadable)."""
    import xarray as xr

    try:
        with xr.open_dataset(path, engine="netcdf4") as ds:
            return int(ds.sizes["trial"])
    except (OSError, ValueError, KeyError):
        return None
