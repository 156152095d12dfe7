"""`infotaxis-bench train`: train a CNWF or transformer surrogate (checkpoints, curves, resume)."""

from __future__ import annotations

from .options import SCENARIO_HELP


def add_parser(sub):
    p = sub.add_parser(
        "train", help="train a learned surrogate (cnwf or transformer) on a scenario"
    )
    p.add_argument("--model", default="cnwf", help="cnwf or transformer")
    p.add_argument("--scenario", default="circle", help=SCENARIO_HELP)
    p.add_argument("--h", type=float, default=None, help="mesh size (default: the scenario's)")
    p.add_argument("--dataset", default=None, help="training dataset .nc (default: generate one)")
    p.add_argument(
        "--n-train", type=int, default=4096, help="instances to generate when no --dataset"
    )
    p.add_argument("--data-seed", type=int, default=0, help="seed of the generated training data")
    p.add_argument("--seed", type=int, default=0, help="seed of batches and sensor sets")
    p.add_argument(
        "--out", default=None, help="run folder (checkpoints, curves); default runs/MODEL-SCENARIO"
    )
    p.add_argument(
        "--max-minutes", type=float, default=30.0, help="wall-clock budget (summed over resumes)"
    )
    p.add_argument("--max-steps", type=int, default=100_000)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--lambda-ot", type=float, default=2.0, help="weight of the entropic W2^2 term")
    p.add_argument(
        "--teacher", type=float, default=1.0, help="weight of the G(f_true) field term (cnwf)"
    )
    p.add_argument(
        "--velocity-weight",
        type=float,
        default=None,
        help="weight of the learned-velocity supervision (cnwf; default 1.0, 0 for transformer)",
    )
    p.add_argument(
        "--source-coupling",
        type=float,
        default=1.0,
        help="cnwf: scale of the field loss's gradient into the source head through G "
        "(1 = joint training as in the paper, 0 = source head trained by the OT term only)",
    )
    p.add_argument(
        "--sensor-layout",
        choices=("uniform", "mixed"),
        default="uniform",
        help="training sensor sets: uniform in the domain, or mixed (half of them clustered, as "
        "active sensing places readings); validation sets stay uniform",
    )
    p.add_argument("--eval-every", type=int, default=250)
    p.add_argument(
        "--patience", type=int, default=12, help="evaluations without improvement before stopping"
    )
    p.add_argument("--workers", type=int, default=2, help="processes for data generation")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument(
        "--model-config",
        default="{}",
        help='JSON overrides, e.g. \'{"d_model": 64, "extra": {"n_coarse": 32}}\'',
    )
    p.add_argument(
        "--export", default=None, help="after training, write the stripped best model here (.pt)"
    )
    p.add_argument("--quiet", action="store_true")
    return p


def run(args) -> int:
    import shutil
    from pathlib import Path

    import torch

    from ..errors import UserInputError
    from ..scenarios.base import scenario_label
    from ..training import TrainConfig, Trainer, export_default
    from .options import model_config

    # values were checked by `options.check_options` (seeds, rates, sizes, --model-config)
    mc = model_config("--model-config", args.model_config)
    out = Path(args.out or f"runs/{args.model}-{scenario_label(args.scenario)}")
    if out.exists() and not out.is_dir():
        raise UserInputError(f"--out {out} exists and is not a folder (a run folder is)")
    if args.dataset is not None and not Path(args.dataset).is_file():
        raise UserInputError(f"--dataset {args.dataset}: no such file")
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = TrainConfig(
        model=args.model,
        scenario=args.scenario,
        h=args.h,
        dataset=args.dataset,
        n_train=args.n_train,
        data_seed=args.data_seed,
        seed=args.seed,
        out=str(out),
        max_minutes=args.max_minutes,
        max_steps=args.max_steps,
        batch=args.batch,
        lr=args.lr,
        lambda_ot=args.lambda_ot,
        teacher=args.teacher,
        velocity_weight=args.velocity_weight,
        source_coupling=args.source_coupling,
        sensor_layout=args.sensor_layout,
        eval_every=args.eval_every,
        checkpoint_every=args.eval_every,
        patience=args.patience,
        workers=args.workers,
        model_config=mc,
    )
    # a run that fails while it is set up (bad names, a model config the model refuses)
    # leaves no run folder and no generated data behind, where it made the folder itself
    made = [d for d in (out, *out.parents) if not d.exists()]
    try:
        trainer = Trainer(cfg, progress=not args.quiet)
    except BaseException:
        if made:
            shutil.rmtree(made[-1], ignore_errors=True)
        raise
    result = trainer.run()
    last = result["last"]
    print(
        f"{args.model}/{args.scenario}: {result['steps']} steps in {result['elapsed_s'] / 60:.1f} min "
        f"({result['stop_reason']}); validation: field {last.get('val_field', float('nan')):.3f}, "
        f"forward {last.get('val_forward', float('nan')):.3f}, entropic W2^2 {last.get('val_ot', float('nan')):.4f}; "
        f"checkpoints in {cfg.out}"
    )
    if args.export:
        export_default(f"{cfg.out}/best.pt", args.export)
        print(f"exported the best checkpoint to {args.export}")
    return 0
