"""`infotaxis-bench run STUDY.py --out PATH.nc`: run a study defined in a Python file."""

from __future__ import annotations


def add_parser(sub):
    p = sub.add_parser(
        "run",
        help="run a study (a Python file defining `study = Study(...)`) and write its results",
        description=(
            "Run a study file: a Python file that defines `study = Study(...)` or a function "
            "`make_study(trials=None)`. Trials are stored as they finish next to --out "
            "(PATH.nc.parts/); re-running the same command resumes an interrupted study."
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
        "--overwrite", action="store_true", help="replace an existing output of a different study"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


# Trials, not BLAS threads, are the parallel unit (see studies.runner); set before numpy loads.
_SINGLE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"}


def run(args) -> int:
    import os

    for key, value in _SINGLE_THREAD_ENV.items():
        os.environ.setdefault(key, value)

    from ..errors import UserInputError
    from ..studies import load_study

    if args.trials is not None and args.trials < 1:
        raise UserInputError(f"--trials must be a positive integer, got {args.trials}")
    if args.seed is not None and args.seed < 0:
        raise UserInputError(f"--seed must be a non-negative integer, got {args.seed}")
    if args.workers is not None and args.workers < 1:
        raise UserInputError(f"--workers must be a positive integer, got {args.workers}")
    draws = None
    if args.draws is not None:
        try:
            draws = tuple(int(v) for v in args.draws.split(","))
        except ValueError:
            draws = ()
        if len(draws) != 2 or min(draws) < 1:
            raise UserInputError(f"--draws expects S,T with positive integers, got {args.draws!r}")
    pcfg = None
    if args.posterior_config is not None:
        import json

        try:
            pcfg = json.loads(args.posterior_config)
        except json.JSONDecodeError as exc:
            raise UserInputError(f"--posterior-config is not JSON ({exc})") from None
        if not isinstance(pcfg, dict):
            raise UserInputError("--posterior-config must be a JSON object")
    study = load_study(
        args.study,
        trials=args.trials,
        seed=args.seed,
        surrogate=args.surrogate,
        draws=draws,
        posterior=args.posterior,
        posterior_config=pcfg,
    )
    ds = study.run(
        executor=args.executor,
        workers=args.workers,
        address=args.address,
        out=args.out,
        progress=not args.quiet,
        overwrite=args.overwrite,
    )
    if not args.quiet:
        final = ds["w2"].isel(iteration=-1).mean("trial")
        summary = ", ".join(
            f"{lab} {v:.3g}" for lab, v in zip(ds["label"].values, final.values, strict=True)
        )
        print(
            f"wrote {args.out}: {ds.sizes['trial']} trials x {ds.sizes['arm']} arms; "
            f"mean final W2: {summary}"
        )
    return 0
