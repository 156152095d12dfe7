"""`infotaxis-bench generate`: a dataset of solved instances."""

from __future__ import annotations

from .options import SCENARIO_HELP


def add_parser(sub):
    p = sub.add_parser(
        "generate", help="solve N instances of a scenario and write a netCDF dataset"
    )
    p.add_argument("--scenario", default="circle", help=SCENARIO_HELP)
    p.add_argument("--n", type=int, default=4096, help="number of instances (default 4096)")
    p.add_argument("--seed", type=int, default=0, help="random seed (dataset is a function of it)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--h", type=float, default=None, help="mesh size (default: the scenario's)")
    p.add_argument("--out", required=True, help="output path, .nc")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    return p


def run(args) -> int:
    from pathlib import Path

    from ..data import generate, write_dataset
    from ..errors import UserInputError

    if Path(args.out).exists() and not args.overwrite:
        raise UserInputError(f"{args.out} exists; pass --overwrite to replace it")
    kwargs = {} if args.h is None else {"h": args.h}
    ds = generate(args.scenario, args.n, args.seed, args.workers, progress=not args.quiet, **kwargs)
    write_dataset(ds, args.out, overwrite=args.overwrite)
    if not args.quiet:
        print(f"wrote {args.out}: {args.n} {args.scenario} instances on {ds.sizes['node']} nodes")
    return 0
