"""Learning curves of a training run: test W2^2 at m = 20 and 100 against training steps.

Scores every weight snapshot of one or more runs (`RUN/snapshots/step-*.pt`, written with
`train --keep-every N`, or any `.pt` files named `step-N.pt` in a folder) on the first `--n`
Table-I test instances (test seed 2026, the sets `infotaxis-bench evaluate` uses), with the
exact W2^2 of the deterministic source estimate, and plots them next to the run's validation
curves (`curves.csv`: field error, forward error and entropic W2^2 at each validation count).

Writes `OUT.csv` (run, step, m, mean W2^2 and its 95 % bootstrap interval) and `OUT.png`.

Usage:
  python benchmarks/learning_curve.py --runs cnwf=runs/cnwf-circle-v3 --n 40 --out reports/accuracy/learning-curve-circle
  python benchmarks/learning_curve.py --runs cnwf=runs/cnwf-circle-v3 --n 40 --out ... --resume
  python benchmarks/learning_curve.py --runs cnwf=runs/cnwf-circle-v3,transformer=runs/transformer-circle-v3 --n 100 --out ...
"""

from __future__ import annotations

import argparse
import csv
import re
from pathlib import Path

import numpy as np


def snapshots(folder: Path) -> list[tuple[int, Path]]:
    found = []
    for d in (folder / "snapshots", folder):
        if d.is_dir():
            for p in d.glob("step-*.pt"):
                m = re.fullmatch(r"step-0*(\d+)\.pt", p.name)
                if m:
                    found.append((int(m.group(1)), p))
    return sorted(set(found))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", required=True, help="LABEL=RUN_FOLDER[:SNAPSHOT_FOLDER],...")
    ap.add_argument("--scenario", default="circle")
    ap.add_argument("--n", type=int, default=40)
    ap.add_argument("--m", default="20,100")
    ap.add_argument("--out", required=True)
    ap.add_argument("--every", type=int, default=1, help="score every k-th snapshot")
    ap.add_argument(
        "--resume",
        action="store_true",
        help="keep the rows of an existing OUT.csv and score only the snapshots it lacks "
        "(the same --n, --m and test seed: scoring is deterministic per snapshot)",
    )
    args = ap.parse_args()
    import torch
    from scipy.stats import bootstrap

    from infotaxis_bench.evaluation import evaluate
    from infotaxis_bench.models.checkpoint import read_checkpoint

    torch.set_num_threads(1)
    ms = tuple(int(v) for v in args.m.split(","))
    rows = []
    out = Path(args.out)
    if args.resume and out.with_suffix(".csv").exists():
        with open(out.with_suffix(".csv")) as fh:
            for r in csv.DictReader(fh):
                rows.append({k: (v if k == "run" else float(v)) for k, v in r.items()})
                rows[-1]["step"], rows[-1]["m"] = int(rows[-1]["step"]), int(rows[-1]["m"])
    done = {(r["run"], r["step"]) for r in rows}
    curves = {}
    for spec in args.runs.split(","):
        label, _, rest = spec.partition("=")
        run, _, snapdir = rest.partition(":")
        run = Path(run)
        found = snapshots(Path(snapdir) if snapdir else run)
        snaps = found[:: args.every]
        if found and snaps[-1] != found[-1]:
            snaps.append(found[-1])  # the curve always ends at the run's last snapshot
        if (run / "curves.csv").exists():
            with open(run / "curves.csv") as fh:
                curves[label] = list(csv.DictReader(fh))
        for step, path in snaps:
            if (label, step) in done:
                continue
            kind = read_checkpoint(path)["model"]  # cnwf or transformer
            ds = evaluate(
                args.scenario,
                models=(f"{label}={kind}",),
                n_test=args.n,
                m_values=ms,
                checkpoints={label: str(path)},
                progress=False,
            )
            for m in ms:
                w = ds["w2_sq"].sel(m=m).values.ravel()
                ci = bootstrap(
                    (w,), np.mean, confidence_level=0.95, random_state=0
                ).confidence_interval
                rows.append(
                    {
                        "run": label,
                        "step": step,
                        "m": m,
                        "w2_sq": float(w.mean()),
                        "lo": ci.low,
                        "hi": ci.high,
                    }
                )
                print(
                    f"{label} step {step} m {m}: W2^2 {w.mean():.4f} [{ci.low:.4f}, {ci.high:.4f}]",
                    flush=True,
                )
    rows.sort(key=lambda r: (r["run"], r["step"], r["m"]))
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out.with_suffix(".csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=["run", "step", "m", "w2_sq", "lo", "hi"])
        w.writeheader()
        w.writerows(rows)
    plot(rows, curves, ms, out.with_suffix(".png"), args)


def plot(rows, curves, ms, path, args) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    ax = axes[0]
    for label in dict.fromkeys(r["run"] for r in rows):
        for m, style in zip(ms, ("-o", "--s", ":^"), strict=False):
            rr = [r for r in rows if r["run"] == label and r["m"] == m]
            x = [r["step"] for r in rr]
            ax.errorbar(
                x,
                [r["w2_sq"] for r in rr],
                yerr=[[r["w2_sq"] - r["lo"] for r in rr], [r["hi"] - r["w2_sq"] for r in rr]],
                fmt=style,
                ms=4,
                capsize=2,
                label=f"{label}, m = {m}",
            )
    ax.set(xscale="log", yscale="log", xlabel="training step", ylabel="test W2² (exact)")
    ax.set_title(f"{args.scenario}: {args.n} test instances (seed 2026)")
    ax.legend(fontsize=8)
    for ax, key, name in (
        (axes[1], "val_ot", "validation entropic W2²"),
        (axes[2], "val_forward", "validation forward error² (G(f_true))"),
    ):
        for label, rec in curves.items():
            steps = [int(r["step"]) for r in rec]
            for m, style in zip(ms, ("-", "--", ":"), strict=False):
                col = f"{key}_m{m}"
                if rec and col in rec[0] and rec[0][col] not in ("", None):
                    ax.plot(steps, [float(r[col]) for r in rec], style, label=f"{label}, m = {m}")
        ax.set(xscale="log", yscale="log", xlabel="training step", title=name)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
