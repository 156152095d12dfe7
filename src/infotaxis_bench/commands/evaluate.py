"""`infotaxis-bench evaluate`: Table-I-style accuracy of surrogates on held-out instances."""

from __future__ import annotations

from .options import SCENARIO_HELP


def add_parser(sub):
    p = sub.add_parser(
        "evaluate", help="source W2 and forward-model error of surrogates on test instances"
    )
    p.add_argument("--scenario", default="circle", help=SCENARIO_HELP)
    p.add_argument(
        "--models",
        default="cnwf,transformer",
        help="comma list of cnwf, transformer, exact (the exact posterior, exact@smc; "
        "exact@gaussian the Gaussian reference), NAME@POSTERIOR; LABEL=NAME entries (with "
        "--checkpoint LABEL=PATH) compare several checkpoints of one model in one run",
    )
    p.add_argument("--n-test", type=int, default=100)
    p.add_argument("--m", default="5,10,20,50,100", help="comma list of sensor counts")
    p.add_argument("--seed", type=int, default=2026, help="test seed (never used in training)")
    p.add_argument("--h", type=float, default=None, help="mesh size (default: the scenario's)")
    p.add_argument(
        "--checkpoint",
        action="append",
        default=[],
        metavar="LABEL=PATH",
        help="use this checkpoint for that model entry instead of the shipped one (repeatable)",
    )
    p.add_argument(
        "--draws",
        default=None,
        metavar="S,T",
        help="also score the posteriors with S source x T field draws (calibration, log score); "
        "an entry NAME@POSTERIOR (e.g. cnwf_vi=cnwf@variational) picks a non-default posterior",
    )
    p.add_argument(
        "--posterior-config",
        action="append",
        default=[],
        metavar="LABEL=JSON",
        help="options of that entry's posterior (--draws), e.g. "
        "'cal=cnwf@mc_dropout' with --posterior-config 'cal={\"calibration\": \"auto\"}'",
    )
    p.add_argument("--heldout", type=int, default=50, help="held-out readings per set (--draws)")
    p.add_argument("--out", default=None, help="write the numbers to this .nc file")
    p.add_argument("--overwrite", action="store_true")
    p.add_argument(
        "--quiet",
        action="store_true",
        help="no progress bar and no summary table: nothing but errors and warnings (give "
        "--out to keep the results)",
    )
    return p


def run(args) -> int:
    from pathlib import Path

    from ..errors import UserInputError
    from ..evaluation import evaluate, summary_table
    from ..paths import atomic_write
    from .options import check_checkpoint, labelled_json_objects, positive_ints
    from .options import draws as parse_draws

    if args.out and Path(args.out).exists() and not args.overwrite:
        raise UserInputError(f"{args.out} exists; pass --overwrite to replace it")
    # values were checked by `options.check_options` (--n-test, --m, --seed, --draws, ...)
    m_values = positive_ints("--m", args.m)
    models = tuple(s.strip() for s in args.models.split(",") if s.strip())
    kinds = {}
    for entry in models:
        label, sep, name = entry.partition("=")
        kinds[label.strip()] = (name if sep else label).partition("@")[0].strip()
    ckpt = {}
    for item in args.checkpoint:
        k, sep, v = item.partition("=")
        if not sep or not k or not v:
            raise UserInputError(f"--checkpoint expects LABEL=PATH, got {item!r}")
        if kinds.get(k) == "exact":
            raise UserInputError(
                f"--checkpoint {item}: {k!r} is the exact reference, which has no checkpoint; "
                "checkpoints are for cnwf and transformer entries"
            )
        if k in ckpt:
            raise UserInputError(f"--checkpoint gives {k!r} twice")
        ckpt[k] = v
    if ckpt:  # a user's checkpoint is checked before any work (a shipped one is known good)
        from ..scenarios import get_scenario

        scenario = get_scenario(args.scenario, **({} if args.h is None else {"h": args.h}))
        for label, path in ckpt.items():
            if kinds.get(label) in ("cnwf", "transformer"):
                check_checkpoint(f"--checkpoint {label}={path}", path, kinds[label], scenario)
    pcfg = labelled_json_objects("--posterior-config", args.posterior_config)
    draws = None if not args.draws else parse_draws("--draws", args.draws)
    ds = evaluate(
        args.scenario,
        models,
        args.n_test,
        m_values,
        args.seed,
        ckpt,
        args.h,
        not args.quiet,
        draws=draws,
        n_heldout=args.heldout,
        posterior_configs=pcfg,
    )
    if not args.quiet:
        print(summary_table(ds))
    if args.out:
        atomic_write(args.out, lambda tmp: ds.to_netcdf(tmp))
        if not args.quiet:
            print(f"wrote {args.out}")
    return 0
