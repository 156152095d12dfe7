"""`infotaxis-bench train`: train a CNWF or transformer surrogate (checkpoints, curves, resume).

`--recipe FILE` (TOML) sets any `TrainConfig` field; options given on the command line win
over the file. Paths in a recipe (`dataset`, `init_from`) are relative to the file's folder.
The shipped models' recipes are in the project's `models/` folder."""

from __future__ import annotations

from .options import SCENARIO_HELP

# command-line option -> TrainConfig field, for options that default to the config's value
FIELDS = (
    "model",
    "scenario",
    "h",
    "dataset",
    "n_train",
    "data_seed",
    "seed",
    "out",
    "max_minutes",
    "max_steps",
    "batch",
    "lr",
    "lambda_ot",
    "ot_eps",
    "teacher",
    "velocity_weight",
    "source_coupling",
    "field_weight",
    "source_loss",
    "sensor_layout",
    "m_dist",
    "m_range",
    "val_m",
    "schedule",
    "device",
    "init_from",
    "eval_every",
    "keep_every",
    "patience",
    "workers",
)


def add_parser(sub):
    p = sub.add_parser(
        "train", help="train a learned surrogate (cnwf or transformer) on a scenario"
    )
    p.add_argument(
        "--recipe",
        default=None,
        help="a TOML file of training settings (e.g. models/cnwf-circle/recipe.toml); "
        "options given here override it",
    )
    p.add_argument("--model", default=None, help="cnwf or transformer (default cnwf)")
    p.add_argument("--scenario", default=None, help=SCENARIO_HELP + " (default circle)")
    p.add_argument("--h", type=float, default=None, help="mesh size (default: the scenario's)")
    p.add_argument("--dataset", default=None, help="training dataset .nc (default: generate one)")
    p.add_argument(
        "--n-train", type=int, default=None, help="instances to generate when no --dataset (4096)"
    )
    p.add_argument(
        "--data-seed", type=int, default=None, help="seed of the generated training data (0)"
    )
    p.add_argument("--seed", type=int, default=None, help="seed of batches and sensor sets (0)")
    p.add_argument(
        "--out", default=None, help="run folder (checkpoints, curves); default runs/MODEL-SCENARIO"
    )
    p.add_argument(
        "--max-minutes",
        type=float,
        default=None,
        help="wall-clock budget of this sitting (default none); a stopped run resumes",
    )
    p.add_argument(
        "--max-steps",
        type=int,
        default=None,
        help="steps of the whole run; the schedule's length (20000)",
    )
    p.add_argument("--batch", type=int, default=None, help="batch size (16)")
    p.add_argument("--lr", type=float, default=None, help="peak learning rate (1e-3)")
    p.add_argument(
        "--schedule",
        choices=("wsd", "cosine"),
        default=None,
        help="learning-rate schedule in steps: wsd (constant, cosine decay over the last 20 %%; "
        "the default) or cosine over the whole run",
    )
    p.add_argument(
        "--lambda-ot", type=float, default=None, help="weight of the entropic W2^2 term (2.0)"
    )
    p.add_argument(
        "--ot-eps",
        type=float,
        default=None,
        help="entropic regularisation of the OT term, a squared length (default: 0.01 at the "
        "circle's extent of 2, scaled with the domain's extent squared)",
    )
    p.add_argument(
        "--teacher", type=float, default=None, help="weight of the G(f_true) field term (cnwf; 1.0)"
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
        default=None,
        help="cnwf: scale of the field loss's gradient into the source head through G "
        "(1 = joint training as in the paper, the default; 0 = source head trained by the OT term only)",
    )
    p.add_argument(
        "--field-weight",
        type=float,
        default=None,
        help="weight of the field error in the loss (1.0); 0 trains a source-only regressor "
        "(the paper's baseline as its text describes it)",
    )
    p.add_argument(
        "--source-loss",
        choices=("ot", "l2"),
        default=None,
        help="the source term: ot (entropic W2^2, the default) or l2 (relative M-norm error of "
        "the source field, a plain regression); weighted by --lambda-ot",
    )
    p.add_argument(
        "--sensor-layout",
        choices=("uniform", "mixed"),
        default=None,
        help="training sensor sets: uniform in the domain (default), or mixed (half of them "
        "clustered, as active sensing places readings); validation sets stay uniform",
    )
    p.add_argument(
        "--m-dist",
        choices=("loguniform", "uniform"),
        default=None,
        help="distribution of the training sets' sensor counts over --m-range (default loguniform)",
    )
    p.add_argument(
        "--m-range", type=_pair, default=None, help="training sensor counts LO,HI (default 5,150)"
    )
    p.add_argument(
        "--val-m", type=_counts, default=None, help="validation sensor counts (default 20,100)"
    )
    p.add_argument(
        "--device", choices=("cpu", "cuda"), default=None, help="where to train (default cpu)"
    )
    p.add_argument(
        "--init-from",
        default=None,
        help="a training checkpoint (last.pt) to continue from when --out holds none yet "
        "(e.g. the committed checkpoint of a recipe)",
    )
    p.add_argument("--eval-every", type=int, default=None, help="steps between validations (250)")
    p.add_argument(
        "--keep-every",
        type=int,
        default=None,
        help="also keep the weights every N steps as snapshots/step-N.pt (learning curves; default 0: none)",
    )
    p.add_argument(
        "--patience",
        type=int,
        default=None,
        help="evaluations without improvement before stopping (12)",
    )
    p.add_argument("--workers", type=int, default=None, help="processes for data generation (2)")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument(
        "--model-config",
        default=None,
        help='JSON overrides, e.g. \'{"d_model": 64, "extra": {"n_coarse": 32}}\'',
    )
    p.add_argument(
        "--export", default=None, help="after training, write the stripped best model here (.pt)"
    )
    p.add_argument(
        "--quiet",
        action="store_true",
        help="no progress bar and no summary: nothing but errors and warnings (on stderr)",
    )
    return p


def _pair(text: str) -> tuple[int, int]:
    import argparse

    try:
        lo, hi = (int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO,HI (two integers), got {text!r}") from None
    return lo, hi


def _counts(text: str) -> tuple[int, ...]:
    import argparse

    try:
        return tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected integers separated by commas, got {text!r}"
        ) from None


def read_recipe(path) -> dict:
    """A recipe file's `TrainConfig` fields (paths made relative to the file's folder)."""
    from pathlib import Path

    import tomllib

    from ..errors import UserInputError
    from ..training.settings import check_train_settings
    from ..training.train import TrainConfig

    path = Path(path)
    if not path.is_file():
        raise UserInputError(f"--recipe {path}: no such file")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UserInputError(f"--recipe {path}: not a TOML file ({exc})") from None
    train = data.get("train", data)
    if not isinstance(train, dict):
        raise UserInputError(f"--recipe {path}: [train] must be a table, got {train!r}")
    # typed exactly as the command line types them (the same check as TrainConfig's)
    check_train_settings(train, TrainConfig, f"--recipe {path}: ")
    for key in ("dataset", "init_from"):
        if train.get(key):
            train[key] = str((path.parent / train[key]).resolve())
    for key in ("m_range", "val_m"):
        if key in train:
            train[key] = tuple(train[key])
    return train


def run(args) -> int:
    import shutil
    from pathlib import Path

    import torch

    from ..errors import UserInputError
    from ..scenarios import scenario_label
    from ..training import TrainConfig, Trainer, export_default
    from ..training.settings import check_train_settings
    from .options import model_config

    # values were checked by `options.check_options` (seeds, rates, sizes, --model-config)
    settings = read_recipe(args.recipe) if args.recipe else {}
    given = {n: getattr(args, n) for n in FIELDS if getattr(args, n, None) is not None}
    check_train_settings(
        given, TrainConfig, as_options=True
    )  # the caps (--batch, --max-steps, ...)
    settings.update(given)
    if args.model_config is not None:
        settings["model_config"] = model_config("--model-config", args.model_config)
    settings.setdefault("model", "cnwf")
    settings.setdefault("scenario", "circle")
    out = Path(
        settings.get("out") or f"runs/{settings['model']}-{scenario_label(settings['scenario'])}"
    )
    settings["out"] = str(out)
    if "eval_every" in settings:
        settings.setdefault("checkpoint_every", settings["eval_every"])
    if out.exists() and not out.is_dir():
        raise UserInputError(f"--out {out} exists and is not a folder (a run folder is)")
    if settings.get("dataset") is not None and not Path(settings["dataset"]).is_file():
        raise UserInputError(f"--dataset {settings['dataset']}: no such file")
    if settings.get("init_from") is not None and not Path(settings["init_from"]).is_file():
        raise UserInputError(f"--init-from {settings['init_from']}: no such file")
    if args.threads:
        torch.set_num_threads(args.threads)
    cfg = TrainConfig(**settings)
    # one run per folder: a second `train` into the same --out fails at once (the lock of
    # `run`, held as `OUT.lock` beside the folder) instead of overwriting the first's checkpoints
    from ..studies.storage import OutputLock

    made = [d for d in (out, *out.parents) if not d.exists()]
    with OutputLock(out):
        # a run that fails while it is set up (bad names, a model config the model refuses)
        # leaves no run folder and no generated data behind, where it made the folder itself
        try:
            trainer = Trainer(cfg, progress=not args.quiet)
        except BaseException:
            if made:
                shutil.rmtree(made[-1], ignore_errors=True)
            raise
        result = trainer.run()
    last = result["last"]
    if args.export:
        export_default(f"{cfg.out}/best.pt", args.export)
    if args.quiet:
        return 0
    print(
        f"{cfg.model}/{cfg.scenario}: {result['steps']} steps, {result['elapsed_s'] / 60:.1f} min in all "
        f"({result['stop_reason']}); validation: field {last.get('val_field', float('nan')):.3f}, "
        f"forward {last.get('val_forward', float('nan')):.3f}, entropic W2^2 {last.get('val_ot', float('nan')):.4f}; "
        f"checkpoints in {cfg.out}"
    )
    if args.export:
        print(f"exported the best checkpoint to {args.export}")
    return 0
