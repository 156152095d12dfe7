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

With `--score N` each row's step-`--steps` weights (`OUT/LABEL/snapshots/`) are also scored
on the first N Table-I test instances (seed 2026) at m = 20 and 100: the exact W2² of the
deterministic source estimate, and each row's paired ratio to `arch 2` with its 95 % paired
bootstrap interval (`stats.ratio_interval`). Per-instance scores go to `OUT/scores.csv` (kept:
a row already scored is not scored again), the table to `--md`. `--score-only` scores the
finished rows without training.

The `arch 2` row is the recipe unchanged (at 3,000 steps the settings of
`models/cnwf-circle-n8192-3k/`). Its stripped step-3,000 weights from this script's run of
2026-12-18 are committed there (`BASELINE`): with `--steps 3000` and no `OUT/arch-2/` run, the
row is scored from that file instead of being trained again (its validation figures are in
`reports/accuracy/ablation-circle.md`), so one new row costs one training. Two runs of the
same recipe on different days differed by about 10 % in test W2² (that report says how).

Usage: python benchmarks/ablation.py --steps 2000 --out runs/ablation [--only basis,flux]
       [--score 100 --md reports/accuracy/ablation-circle.md] [--score-only]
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
    "moves": "static centres",
    "fourier": "fourier 1x32",
    "dropout": "dropout 0.1",
    "m": "m 5-40",
}


# the committed step-3,000 weights of the `arch 2` row (see the docstring)
BASELINE = Path("models/cnwf-circle-n8192-3k/cnwf-circle-n8192-3k.pt")
BASELINE_STEPS = 3000


def _committed_baseline(label, args) -> Path | None:
    """The committed `arch 2` weights when they stand in for a run of this invocation."""
    run = Path(args.out) / label.replace(" ", "-")
    if (
        label == "arch 2"
        and args.steps == BASELINE_STEPS
        and args.recipe == "models/cnwf-circle/recipe.toml"
        and not (run / "last.pt").exists()
        and BASELINE.is_file()
    ):
        return BASELINE
    return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--recipe", default="models/cnwf-circle/recipe.toml")
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--out", default="runs/ablation")
    ap.add_argument(
        "--only", default="", help="comma-separated: basis, moves, flux, fourier, dropout, m"
    )
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--score", type=int, default=0, help="test instances to score (0: none)")
    ap.add_argument("--score-only", action="store_true", help="score finished rows, no training")
    ap.add_argument("--md", default="", help="where to write the scored table (markdown)")
    args = ap.parse_args()
    import torch

    from infotaxis_bench.training import TrainConfig, Trainer

    torch.set_num_threads(1)
    recipe = tomllib.loads(Path(args.recipe).read_text())["train"]
    recipe.pop("init_from", None)
    for k in ("m_range", "val_m"):
        recipe[k] = tuple(recipe[k])
    labels = ["arch 2"] + ([KEYS[k] for k in args.only.split(",")] if args.only else list(ROWS)[1:])
    if args.score_only:
        score(labels, args)
        return
    results = {}
    for label in labels:
        if _committed_baseline(label, args):
            print(f"{label}: the committed {BASELINE} (not trained again)", flush=True)
            continue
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
    if args.score:
        score(labels, args)


SCORE_FIELDS = ["label", "step", "m", "instance", "w2_sq"]


def score(labels, args, ms=(20, 100)) -> None:
    """Test W2² of each row's step-`args.steps` weights, and its paired ratio to `arch 2`."""
    import csv

    import numpy as np

    from infotaxis_bench.evaluation import evaluate
    from infotaxis_bench.stats import mean_interval, ratio_interval

    path = Path(args.out) / "scores.csv"
    rows = list(csv.DictReader(path.open())) if path.exists() else []
    have = {(r["label"], int(r["step"])) for r in rows}
    for label in labels:
        w = _committed_baseline(label, args) or (
            Path(args.out) / label.replace(" ", "-") / "snapshots" / f"step-{args.steps:06d}.pt"
        )
        if (label, args.steps) in have:
            continue
        if not w.is_file():
            print(f"{label}: no weights at step {args.steps} ({w}); not scored", flush=True)
            continue
        ds = evaluate("circle", models=("pt=cnwf",), n_test=args.score, m_values=ms,
                      checkpoints={"pt": str(w)}, progress=False)  # fmt: skip
        for m in ms:
            for i, v in enumerate(ds["w2_sq"].sel(m=m).values.ravel()):
                rows.append({"label": label, "step": args.steps, "m": m, "instance": i,
                             "w2_sq": v})  # fmt: skip
        tmp = path.with_suffix(".tmp")
        with tmp.open("w", newline="") as f:
            wr = csv.DictWriter(f, SCORE_FIELDS)
            wr.writeheader()
            wr.writerows(rows)
        tmp.replace(path)  # atomic: an interrupted scoring keeps the rows before it
        print(f"{label}: scored", flush=True)
    by = {}
    for r in rows:
        if int(r["step"]) == args.steps:
            by.setdefault((r["label"], int(r["m"])), {})[int(r["instance"])] = float(r["w2_sq"])
    lines = [
        f"Test W2² at step {args.steps:,} (first {args.score} Table-I instances, seed 2026), "
        "and the paired ratio to `arch 2`:",
        "",
        "| run | " + " | ".join(f"W2² m = {m} | / arch 2, m = {m}" for m in ms) + " |",
        "|---|" + "---|---|" * len(ms),
    ]
    for label in labels:
        cells = []
        for m in ms:
            got, base = by.get((label, m)), by.get(("arch 2", m))
            if not got:
                cells += ["–", "–"]
                continue
            w = np.array([got[i] for i in sorted(got)])
            mean, lo, hi, _ = mean_interval(w, nonnegative=True)
            cells.append(f"{mean:.3f} [{lo:.3f}, {hi:.3f}]")
            if base and label != "arch 2" and sorted(base) == sorted(got):
                b = np.array([base[i] for i in sorted(base)])
                r, rlo, rhi = ratio_interval(w, b)
                cells.append(f"{r:.2f} [{rlo:.2f}, {rhi:.2f}]")
            else:
                cells.append("1" if label == "arch 2" else "–")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.md:
        Path(args.md).write_text(text)


if __name__ == "__main__":
    main()
