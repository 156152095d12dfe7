"""Test W2^2 against training-set size: the paper's "data-sparse" claim as a curve.

Scores one weight file per (model, training-set size, step) on the first `--n` Table-I test
instances (test seed 2026, the sets `infotaxis-bench evaluate` uses) with the exact W2^2 of the
deterministic source estimate, at m = 20 and 100, and plots W2^2 against the number of
training instances, one line per model and step budget. The CNWF / transformer ratio at each
size is the paired ratio of means (the same instances and sensor sets) with its 95 % paired
bootstrap interval (`stats.ratio_interval`); each mean has its Student-t interval.

Each point is `LABEL=MODEL:N_TRAIN:STEP:WEIGHTS` (MODEL `cnwf` or `transformer`; LABEL
groups the points of one line, e.g. `cnwf@3000`). Per-instance scores go to `OUT.csv`
(one row per point, m and instance), so `--resume` scores only the points it lacks;
`OUT.png` is the figure and `OUT.md` the table.

Usage:
  python benchmarks/data_size_curve.py --n 100 --out reports/accuracy/data-size-circle \\
    --points cnwf@3000=cnwf:512:3000:runs/cnwf-circle-n512/snapshots/step-003000.pt,...
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

FIELDS = ["label", "model", "n_train", "step", "m", "instance", "w2_sq"]


def parse_points(spec: str) -> list[dict]:
    points = []
    for item in filter(None, spec.split(",")):
        label, eq, rest = item.partition("=")
        parts = rest.split(":", 3)
        if not eq or len(parts) != 4 or parts[0] not in ("cnwf", "transformer"):
            raise SystemExit(
                f"--points: {item!r} is not LABEL=MODEL:N_TRAIN:STEP:WEIGHTS "
                "(MODEL cnwf or transformer)"
            )
        model, n, step, path = parts
        if not Path(path).is_file():
            raise SystemExit(f"--points: weights {path!r} of {label} not found")
        points.append(
            {"label": label, "model": model, "n_train": int(n), "step": int(step), "path": path}
        )
    return points


def score(points, n, ms, rows, scenario):
    from infotaxis_bench.evaluation import evaluate

    done = {(r["label"], r["n_train"]) for r in rows}
    for p in points:
        if (p["label"], p["n_train"]) in done:
            continue
        ds = evaluate(
            scenario,
            models=(f"pt={p['model']}",),
            n_test=n,
            m_values=ms,
            checkpoints={"pt": p["path"]},
            progress=False,
        )
        for m in ms:
            w = ds["w2_sq"].sel(m=m).values.ravel()
            for i, v in enumerate(w):
                rows.append({**{k: p[k] for k in FIELDS[:4]}, "m": m, "instance": i, "w2_sq": v})
            print(f"{p['label']} n={p['n_train']} m={m}: W2^2 {w.mean():.4f}", flush=True)
    return rows


def table(rows, ms) -> tuple[list[dict], str]:
    from infotaxis_bench.stats import mean_interval, ratio_interval

    groups: dict = {}
    for r in rows:
        g = groups.setdefault(
            (r["label"], r["n_train"], r["m"]), {"model": r["model"], "step": r["step"], "w": {}}
        )
        g["w"][r["instance"]] = r["w2_sq"]
    summary = {}
    for key in sorted(groups, key=lambda k: k[:2]):
        g = groups[key]
        w = np.array([g["w"][i] for i in sorted(g["w"])])
        mean, lo, hi, _ = mean_interval(w, nonnegative=True)
        label, n, m = key
        summary[key] = dict(
            label=label, model=g["model"], step=g["step"], n_train=n, m=m, mean=float(mean),
            lo=float(lo), hi=float(hi), w=w,
        )  # fmt: skip
    lines = [
        "| model, steps | n train | " + " | ".join(f"W2² m = {m}" for m in ms) + " |",
        "|---|---|" + "---|" * len(ms),
    ]
    for label in dict.fromkeys(k[0] for k in summary):
        for n in sorted({k[1] for k in summary if k[0] == label}):
            cells = []
            for m in ms:
                s = summary.get((label, n, m))
                cells.append(f"{s['mean']:.3f} [{s['lo']:.3f}, {s['hi']:.3f}]" if s else "–")
            lines.append(f"| {label} | {n:,} | " + " | ".join(cells) + " |")
    # the paired CNWF / transformer ratio where both were scored at one size and step
    transformer = {
        (s["n_train"], s["m"], s["step"]): s
        for s in summary.values()
        if s["model"] == "transformer"
    }
    ratio_lines = []
    for s in summary.values():
        tr = transformer.get((s["n_train"], s["m"], s["step"]))
        if s["model"] == "cnwf" and tr and len(tr["w"]) == len(s["w"]):
            r, lo, hi = ratio_interval(s["w"], tr["w"])
            ratio_lines.append(
                f"| {s['step']:,} | {s['n_train']:,} | {s['m']} | {r:.2f} [{lo:.2f}, {hi:.2f}] |"
            )
    if ratio_lines:
        lines += [
            "",
            "| steps | n train | m | CNWF / transformer (paired bootstrap) |",
            "|---|---|---|---|",
            *ratio_lines,
        ]
    return list(summary.values()), "\n".join(lines) + "\n"


def plot(summary, ms, path, n) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(ms), figsize=(6 * len(ms), 4.2), squeeze=False)
    for ax, m in zip(axes[0], ms, strict=True):
        for label in dict.fromkeys(s["label"] for s in summary):
            ss = sorted(
                (s for s in summary if s["label"] == label and s["m"] == m),
                key=lambda s: s["n_train"],
            )
            x = [s["n_train"] for s in ss]
            y = [s["mean"] for s in ss]
            err = [[s["mean"] - s["lo"] for s in ss], [s["hi"] - s["mean"] for s in ss]]
            if not ss:
                continue
            # colour by model, marker and line by step budget
            colour = "C0" if ss[0]["model"] == "cnwf" else "C3"
            k = sorted({s["step"] for s in summary}).index(ss[0]["step"])
            style = ("-o", "--*", ":^", "-.s")[k % 4]
            ax.errorbar(
                x, y, yerr=err, fmt=style, color=colour, ms=6 + 3 * (k > 0), capsize=3, label=label
            )
        ax.set(xscale="log", yscale="log", xlabel="training instances", ylabel="test W2² (exact)")
        ax.set_title(f"m = {m}: {n} test instances (seed 2026)")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--points", required=True, help="LABEL=MODEL:N_TRAIN:STEP:WEIGHTS,...")
    ap.add_argument("--scenario", default="circle")
    ap.add_argument("--n", type=int, default=100, help="test instances")
    ap.add_argument("--m", default="20,100")
    ap.add_argument("--out", required=True)
    ap.add_argument("--resume", action="store_true", help="keep OUT.csv's scored points")
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)
    ms = tuple(int(v) for v in args.m.split(","))
    points = parse_points(args.points)
    out = Path(args.out)
    rows = []
    if args.resume and out.with_suffix(".csv").exists():
        with open(out.with_suffix(".csv")) as fh:
            for r in csv.DictReader(fh):
                rows.append(
                    {
                        **{k: r[k] for k in ("label", "model")},
                        **{k: int(r[k]) for k in ("n_train", "step", "m", "instance")},
                        "w2_sq": float(r["w2_sq"]),
                    }
                )
        kept = {(p["label"], p["n_train"]) for p in points}
        rows = [r for r in rows if (r["label"], r["n_train"]) in kept and r["m"] in ms]
    rows = score(points, args.n, ms, rows, args.scenario)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    tmp.replace(out.with_suffix(".csv"))
    summary, md = table(rows, ms)
    out.with_suffix(".md").write_text(md)
    print(md)
    plot(summary, ms, out.with_suffix(".png"), args.n)


if __name__ == "__main__":
    main()
