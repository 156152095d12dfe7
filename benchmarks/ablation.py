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
* `m 5-40`        — the arch-1 training sensor counts (uniform 5..40);
* `dropout src 0.02`, `dropout src 0.1` — the dropout sweep: the source level's rate (node
  decoder and source head, 0.05 in the recipe) at 0.02 and 0.1, every other module as the
  recipe has it (`--only dropout-src`);
* `arch 2 seed 1` — the recipe with another seed (initial weights, batches, dropout masks;
  the same data): the run-to-run spread a row's effect is read against (`--only seed`);
* seed replicas (`--only seeds`, `REPLICAS`): `arch 2 seed 2` and the rows at the edge of the
  spread (`fourier 1x32`, `dropout src 0.02`, `static centres`) with seed 1. A row with seed s
  is paired with `arch 2` at seed s; the scored table adds one pooled row per design, its ratio
  paired over (seed, instance).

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

from infotaxis_bench.models.learned import DROPOUT_RATES

ROWS = {
    "arch 2": ({}, {}),
    "basis mlp": ({"extra": {"basis": "mlp"}}, {}),
    "static centres": ({"extra": {"basis_moves": False}}, {}),
    "flux legacy": ({"extra": {"flux_bound": "legacy"}}, {}),
    "fourier 1x32": ({"fourier_scales": None, "n_fourier": 32}, {}),
    "dropout 0.1": ({"dropout": 0.1, "dropout_rates": {}}, {}),
    "m 5-40": ({}, {"m_range": (5, 40), "m_dist": "uniform"}),
    "arch 2 seed 1": ({}, {"seed": 1}),
    **{
        f"dropout src {r:g}": (
            {"dropout_rates": {**DROPOUT_RATES, "decoder": r, "source_head": r}},
            {},
        )
        for r in (0.02, 0.1)
    },
}
# seed replicas: the recipe and the design rows whose single-seed effect was at the edge of
# the run-to-run spread, trained again with other seeds (`--only seeds`); each is paired with
# `arch 2` at its own seed, and `--score` also pools a design's seeds into one paired ratio
REPLICAS = {
    "fourier 1x32": (1,),
    "arch 2": (2,),
    "dropout src 0.02": (1,),
    "static centres": (1,),
}
for _label, _seeds in REPLICAS.items():
    for _s in _seeds:
        ROWS[f"{_label} seed {_s}"] = (ROWS[_label][0], {**ROWS[_label][1], "seed": _s})
KEYS = {
    "basis": "basis mlp",
    "flux": "flux legacy",
    "moves": "static centres",
    "fourier": "fourier 1x32",
    "dropout": "dropout 0.1",
    "m": "m 5-40",
    "seed": "arch 2 seed 1",
    "dropout-src": ["dropout src 0.02", "dropout src 0.1"],
    "seeds": [f"{lab} seed {s}" for lab, ss in REPLICAS.items() for s in ss],
}


def split_seed(label: str) -> tuple[str, int]:
    """`"fourier 1x32 seed 1"` -> `("fourier 1x32", 1)`; a label without a seed is seed 0."""
    head, sep, tail = label.rpartition(" seed ")
    return (head, int(tail)) if sep and tail.isdigit() else (label, 0)


def baseline_of(label: str) -> str:
    """The `arch 2` run a row is paired with: the recipe at the row's own seed."""
    _, s = split_seed(label)
    return "arch 2" if s == 0 else f"arch 2 seed {s}"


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
        "--only",
        default="",
        help="comma-separated: " + ", ".join(KEYS),
    )
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--score", type=int, default=0, help="test instances to score (0: none)")
    ap.add_argument("--score-only", action="store_true", help="score finished rows, no training")
    ap.add_argument("--md", default="", help="where to write the scored table (markdown)")
    ap.add_argument(
        "--calibration",
        type=int,
        default=0,
        help="validation instances on which to measure each row's MC-dropout calibration",
    )
    args = ap.parse_args()
    import torch

    from infotaxis_bench.training import TrainConfig, Trainer

    torch.set_num_threads(1)
    recipe = tomllib.loads(Path(args.recipe).read_text())["train"]
    recipe.pop("init_from", None)
    for k in ("m_range", "val_m"):
        recipe[k] = tuple(recipe[k])
    unknown = [k for k in args.only.split(",") if k and k not in KEYS]
    if unknown:
        raise SystemExit(f"--only: unknown {unknown}; choose from {', '.join(KEYS)}")
    picked = [KEYS[k] for k in args.only.split(",") if k]
    labels = ["arch 2"] + (
        [lab for p in picked for lab in ([p] if isinstance(p, str) else p)]
        if picked
        else list(ROWS)[1:]
    )
    if args.score_only:
        if args.score:
            score(labels, args)
        if args.calibration:
            calibration(labels, args)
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
    if args.calibration:
        calibration(labels, args)


SCORE_FIELDS = ["label", "step", "m", "instance", "w2_sq"]


def _write_rows(path: Path, fields, rows) -> None:
    """`rows` (dicts) as a CSV at `path`, atomically."""
    import csv

    from infotaxis_bench.paths import atomic_write

    def write(tmp):
        with open(tmp, "w", newline="") as f:
            wr = csv.DictWriter(f, fields)
            wr.writeheader()
            wr.writerows(rows)

    atomic_write(path, write)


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
        w = _weights(label, args)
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
        _write_rows(path, SCORE_FIELDS, rows)  # an interrupted scoring keeps the rows before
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
            got, base = by.get((label, m)), by.get((baseline_of(label), m))
            if not got:
                cells += ["–", "–"]
                continue
            w = np.array([got[i] for i in sorted(got)])
            mean, lo, hi, _ = mean_interval(w, nonnegative=True)
            cells.append(f"{mean:.3f} [{lo:.3f}, {hi:.3f}]")
            if base and label != baseline_of(label) and sorted(base) == sorted(got):
                b = np.array([base[i] for i in sorted(base)])
                r, rlo, rhi = ratio_interval(w, b)
                cells.append(f"{r:.2f} [{rlo:.2f}, {rhi:.2f}]")
            else:
                cells.append("1" if label == baseline_of(label) else "–")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines += pooled(by, ms)
    text = "\n".join(lines) + "\n"
    print(text)
    if args.md:
        Path(args.md).write_text(text)


def pooled(by, ms) -> list[str]:
    """Table rows pooling each design's seeds: the paired ratio to `arch 2` at the same seed
    over every (seed, instance) pair that both have, with its paired bootstrap interval.
    Designs scored at one seed only get no row; `arch 2` pools its seeds against seed 0's
    run, the spread between seeds (so its ratio is the seed-to-seed ratio, not 1)."""
    import numpy as np

    from infotaxis_bench.stats import ratio_interval

    designs = {}
    for label, _m in by:
        design, s = split_seed(label)
        designs.setdefault(design, set()).add(s)
    out = []
    for design, seeds in designs.items():
        if len(seeds) < 2:
            continue
        cells = []
        for m in ms:
            w, b = [], []
            for s in sorted(seeds):
                if design == "arch 2" and s == 0:
                    continue  # the recipe's other seeds are read against seed 0
                label = design if s == 0 else f"{design} seed {s}"
                base = "arch 2" if design == "arch 2" else baseline_of(label)
                got, ref = by.get((label, m), {}), by.get((base, m), {})
                both = sorted(set(got) & set(ref))
                w += [got[i] for i in both]
                b += [ref[i] for i in both]
            if not w:
                cells.append("–")
                continue
            r, lo, hi = ratio_interval(np.array(w), np.array(b))
            cells.append(f"{r:.2f} [{lo:.2f}, {hi:.2f}] ({len(w)} pairs)")
        seeds_txt = ", ".join(str(s) for s in sorted(seeds))
        what = "other seeds / seed 0" if design == "arch 2" else "/ arch 2 at its seed"
        out.append(f"| {design}, seeds {seeds_txt} pooled ({what}) | " +
                   " | ".join(f"| {c}" for c in cells) + " |")  # fmt: skip
    return out


def _weights(label, args) -> Path:
    return _committed_baseline(label, args) or (
        Path(args.out) / label.replace(" ", "-") / "snapshots" / f"step-{args.steps:06d}.pt"
    )


CAL_FIELDS = ["label", "step", "m", "instance", "com_x", "com_y", "com_w2", "pred_cov", "pred_n"]


def calibration(labels, args, ms=(20, 100), draws=(8, 4), n_source=64, n_heldout=50) -> None:
    """Both draw levels of each row's MC-dropout posterior (shared masks, as BALD draws them)
    on `args.calibration` validation instances (seed 1, never the test seed), at m = 20, 100:

    * the source level: whether the central 90 % interval of the source's centre of mass over
      `n_source` source draws holds the true centre (x and y), and the exact W2² of the draws'
      mean source;
    * the field level: the fraction of `n_heldout` held-out noisy readings inside the central
      90 % interval of the S x T = 8 x 4 predictive draws (sensor noise added), the readings
      and held-out points seeded as `infotaxis-bench calibrate` seeds them.

    A calibrated posterior covers 0.90 at both. Per-instance rows go to
    `OUT/calibration.csv` (kept: a row already measured is not measured again)."""
    import csv

    import numpy as np

    from infotaxis_bench.data import generate
    from infotaxis_bench.metrics import cost_matrix, w2_squared
    from infotaxis_bench.models import load_surrogate
    from infotaxis_bench.posteriors.calibration import VALIDATION_SEED
    from infotaxis_bench.posteriors.mc_dropout import MCDropoutPosterior
    from infotaxis_bench.scenarios import get_scenario
    from infotaxis_bench.stats import mean_interval
    from infotaxis_bench.training.sampler import ObservationSampler
    from infotaxis_bench.validation import heldout_set, sensor_set

    seed = VALIDATION_SEED
    sc = get_scenario("circle")
    dom = sc.domain
    data = generate(sc.name, args.calibration, seed, 1, False)
    F, U = data["f"].values, data["u"].values
    sampler = ObservationSampler(dom, sigma=sc.sigma)
    C = cost_matrix(dom.points)
    post = MCDropoutPosterior(masks="shared")

    def centroid(f):
        w = np.atleast_2d(f) * dom.weights
        return (w @ dom.points) / w.sum(1, keepdims=True)

    path = Path(args.out) / "calibration.csv"
    rows = list(csv.DictReader(path.open())) if path.exists() else []
    have = {(r["label"], int(r["step"]), int(r["instance"])) for r in rows}
    for label in labels:
        w = _weights(label, args)
        todo = [i for i in range(args.calibration) if (label, args.steps, i) not in have]
        if not todo:
            continue
        if not w.is_file():
            print(f"{label}: no weights at step {args.steps} ({w}); not measured", flush=True)
            continue
        sur = load_surrogate("cnwf", sc, checkpoint=str(w))
        for i in todo:
            true_c = centroid(F[i])[0]
            for m in ms:
                obs = sensor_set(sampler, U[i], m, (seed, i, m))
                s = post.sample(sur, obs, n_source, 1, np.random.default_rng([seed, i, m, 3]))
                c = centroid(s.source)
                inside = []
                for j in range(2):
                    lo, hi = np.quantile(c[:, j], [0.05, 0.95])
                    inside.append(float(lo <= true_c[j] <= hi))
                mean = s.source.mean(0)
                com_w2 = w2_squared(mean, F[i], dom.points, dom.weights, C, 1e-6)
                cells, bary, noise = heldout_set(sampler, (seed, i, m, 1), n_heldout)
                tri = dom.triangles[cells]
                d = np.einsum("kv,kv->k", bary, U[i][tri]) + sc.sigma * noise
                ps = post.sample(
                    sur, obs, draws[0], draws[1], np.random.default_rng([seed, i, m, 2])
                )
                fld = ps.field.reshape(-1, ps.field.shape[-1])
                pred = np.einsum("kv,skv->sk", bary, fld[:, tri])
                pred = pred + sc.sigma * np.random.default_rng([seed, i, m, 4]).standard_normal(
                    pred.shape
                )
                lo, hi = np.quantile(pred, [0.05, 0.95], axis=0)
                rows.append({"label": label, "step": args.steps, "m": m, "instance": i,
                             "com_x": inside[0], "com_y": inside[1], "com_w2": com_w2,
                             "pred_cov": float(np.mean((d >= lo) & (d <= hi))),
                             "pred_n": n_heldout})  # fmt: skip
        _write_rows(path, CAL_FIELDS, rows)
        print(f"{label}: calibration measured", flush=True)
    lines = [
        f"MC-dropout calibration at step {args.steps:,} ({args.calibration} validation "
        f"instances, seed {seed}; shared masks; 90 % intervals, calibrated = 0.90):",
        "",
        "| run | m | centre of mass covered (x, y pooled) | W2² of the mean of "
        f"{n_source} draws | held-out readings covered ({draws[0]} x {draws[1]} draws) |",
        "|---|---|---|---|---|",
    ]
    for label in labels:
        for m in ms:
            got = [r for r in rows if r["label"] == label and int(r["step"]) == args.steps
                   and int(r["m"]) == m and int(r["instance"]) < args.calibration]  # fmt: skip
            if not got:
                continue
            com = np.array([float(r[k]) for r in got for k in ("com_x", "com_y")])
            se = np.sqrt(com.mean() * (1 - com.mean()) / len(com))
            w2, lo, hi, _ = mean_interval([float(r["com_w2"]) for r in got], nonnegative=True)
            pc = np.array([float(r["pred_cov"]) for r in got])
            lines.append(
                f"| {label} | {m} | {com.mean():.2f} ± {se:.2f} | {w2:.3f} [{lo:.3f}, {hi:.3f}] "
                f"| {pc.mean():.2f} ± {pc.std(ddof=1) / np.sqrt(len(pc)):.2f} |"
            )
    text = "\n".join(lines) + "\n"
    print(text)
    if args.md:
        with Path(args.md).open("a") as f:
            f.write("\n" + text)


if __name__ == "__main__":
    main()
