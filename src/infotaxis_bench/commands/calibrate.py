"""`infotaxis-bench calibrate`: fit the MC-dropout predictive calibration on validation data."""

from __future__ import annotations

from .options import SCENARIO_HELP


def add_parser(sub):
    p = sub.add_parser(
        "calibrate",
        help="fit field-spread inflation and model discrepancy of a learned surrogate's "
        "MC-dropout posterior on validation instances",
    )
    p.add_argument("--model", required=True, choices=("cnwf", "transformer"))
    p.add_argument("--scenario", default="circle", help=SCENARIO_HELP)
    p.add_argument("--checkpoint", default=None, help="default: the shipped model")
    p.add_argument("--n-val", type=int, default=50, help="validation instances")
    p.add_argument("--m", default="5,10,20,50,100", help="comma list of sensor counts")
    p.add_argument("--seed", type=int, default=1, help="validation seed (not the test seed)")
    p.add_argument("--draws", default="8,4", metavar="S,T")
    p.add_argument("--heldout", type=int, default=50, help="held-out readings per set")
    p.add_argument("--h", type=float, default=None, help="mesh size (default: the scenario's)")
    p.add_argument(
        "--out", default=None, help="default: <checkpoint>.calibration.json next to the checkpoint"
    )
    p.add_argument("--overwrite", action="store_true")
    p.add_argument(
        "--quiet",
        action="store_true",
        help="no progress bar and no summary: nothing but errors and warnings (on stderr)",
    )
    return p


def run(args) -> int:
    from pathlib import Path

    from ..errors import UserInputError
    from ..models.checkpoint import default_checkpoint
    from ..posteriors.calibration import calibration_path, write_calibration
    from ..validation import calibrate
    from .options import check_checkpoint, draws, positive_ints

    if args.checkpoint is not None:  # a user's checkpoint is checked before any work
        from ..scenarios import get_scenario

        scenario = get_scenario(args.scenario, **({} if args.h is None else {"h": args.h}))
        check_checkpoint("--checkpoint", args.checkpoint, args.model, scenario)
    ckpt = args.checkpoint or default_checkpoint(args.model, args.scenario)
    target = Path(args.out) if args.out else calibration_path(ckpt)
    if target.exists() and not args.overwrite:
        raise UserInputError(f"{target} exists; pass --overwrite to replace it")
    record = calibrate(
        args.model,
        args.scenario,
        args.checkpoint,
        args.n_val,
        positive_ints("--m", args.m),
        args.seed,
        draws("--draws", args.draws),
        args.heldout,
        h=args.h,
        progress=not args.quiet,
    )
    path = write_calibration(record, target)
    if args.quiet:
        return 0
    print(
        f"{args.model}/{args.scenario}: pooled inflation {record['inflation']:.3g}, discrepancy "
        f"{record['discrepancy']:.3g} (sigma {record['sigma']:.3g}); {record['seconds']} s"
    )
    print(
        "| m | inflation | discrepancy | log score raw / pooled / per m | 90 % coverage raw / pooled / per m |"
    )
    print("|---|---|---|---|---|")
    t = record["by_m"]
    for k, m in enumerate(t["m"]):
        r = record["scores"][str(m)]
        print(
            f"| {m} | {t['inflation'][k]:.3g} | {t['discrepancy'][k]:.3g} | "
            f"{r['log_score_raw']:.3g} / {r['log_score_pooled']:.3g} / {r['log_score_by_m']:.3g} | "
            f"{r['coverage90_raw']:.2f} / {r['coverage90_pooled']:.2f} / {r['coverage90_by_m']:.2f} |"
        )
    print(f"wrote {path}")
    return 0
