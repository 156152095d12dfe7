"""Ablations of the arch-2 CNWF: each design change on against off, at equal steps, same data,
same seed, same schedule.

Rows (each a training run of `--steps` steps from the circle recipe's settings, with the
schedule compressed to those steps):

* `arch 2`        — the recipe as it is;
* `basis mlp`     — the arch-1 basis head (MLP of node features and pooled latent);
* `static centres` — the attention basis without its per-reading centre moves;
* `flux legacy`   — the arch-1 bound on the nonlinear flux;
* `fourier 1x32`  — the arch-1 positional features (32 features at scale 1);
* `dropout 0.1`   — the arch-1 dropout (0.1 in every module);
* `m 5-40`        — the arch-1 training sensor counts (uniform 5..40).

Each run writes `OUT/LABEL/` (resumable: re-running the command continues unfinished runs) and
the table reports the last validation at m = 20 and 100 (field error, forward error, entropic
W2^2) and the basis' effective rank. Runs are sequential, one thread each.

Usage: python benchmarks/ablation.py --steps 2000 --out runs/ablation [--only basis,flux]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import tomllib

ROWS = {
    "arch 2": ({}, {}),
    "basis mlp": ({"extra": {"basis": "mlp"}}, {}),
    "static centres": ({"extra": {"basis_moves": False}}, {}),
    "flux legacy": ({"extra": {"flux_bound": "legacy"}}, {}),
    "fourier 1x32": ({"fourier_scales": None, "n_fourier": 32}, {}),
    "dropout 0.1": ({"dropout": 0.1, "dropout_rates": {}}, {}),
    "m 5-40": ({}, {"m_range": (5, 40), "m_dist": "uniform"}),
}
KEYS = {
    "basis": "basis mlp",
    "flux": "flux legacy",
    "fourier": "fourier 1x32",
    "dropout": "dropout 0.1",
    "m": "m 5-40",
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--recipe", default="models/cnwf-circle/recipe.toml")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--out", default="runs/ablation")
    ap.add_argument(
        "--only", default="", help="comma-separated: basis, moves, flux, fourier, dropout, m"
    )
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    import torch

    from infotaxis_bench.training import TrainConfig, Trainer

    torch.set_num_threads(1)
    recipe = tomllib.loads(Path(args.recipe).read_text())["train"]
    recipe.pop("init_from", None)
    for k in ("m_range", "val_m"):
        recipe[k] = tuple(recipe[k])
    labels = ["arch 2"] + ([KEYS[k] for k in args.only.split(",")] if args.only else list(ROWS)[1:])
    results = {}
    for label in labels:
        mc_over, tc_over = ROWS[label]
        mc = dict(recipe.get("model_config", {}))
        extra = {**mc.get("extra", {}), **mc_over.get("extra", {})}
        mc.update({k: v for k, v in mc_over.items() if k != "extra"})
        if extra:
            mc["extra"] = extra
        cfg = TrainConfig(
            **{
                **recipe,
                **tc_over,
                "out": str(Path(args.out) / label.replace(" ", "-")),
                "max_steps": args.steps,
                "eval_every": max(args.steps // 8, 1),
                "checkpoint_every": max(args.steps // 8, 1),
                "model_config": mc,
                "device": args.device,
            }
        )
        tr = Trainer(cfg, progress=False)
        res = tr.run()
        results[label] = (res, tr.history[-1])
        print(f"{label}: {res['steps']} steps, {res['elapsed_s'] / 60:.1f} min", flush=True)
    print(f"\n{args.steps} steps each, data seed {recipe['data_seed']}, seed {recipe['seed']}\n")
    cols = [
        "val_field_m20",
        "val_forward_m20",
        "val_ot_m20",
        "val_field_m100",
        "val_forward_m100",
        "val_ot_m100",
        "val_basis_rank",
    ]
    print("| run | " + " | ".join(cols) + " | minutes |")
    print("|---|" + "---|" * (len(cols) + 1))
    for label, (res, last) in results.items():
        cells = [f"{last.get(c, float('nan')):.4f}" for c in cols[:-1]] + [
            f"{last.get(cols[-1], float('nan')):.1f}"
        ]
        print(f"| {label} | " + " | ".join(cells) + f" | {res['elapsed_s'] / 60:.1f} |")


if __name__ == "__main__":
    main()
