"""Table I two ways, and the coarse-size sweep: learned models scored on the 100 Table-I test
instances, and the paired ratios that decide the paper's central claim.

Each row `LABEL=MODEL:N_C:STEP:WEIGHTS` (MODEL `cnwf` or `transformer`, N_C the CNWF's coarse
functions, 0 for a transformer) is scored as `data_size_curve.py` scores its points: the exact
W2^2 of the deterministic source estimate on the first `--n` instances of test seed 2026, at
m = 20 and 100, per instance in OUT.csv (`--resume` scores only what it lacks; rows may also
be taken over from another such file with `--take FILE:LABEL`, e.g. the data-size curve's
equal-budget pair, since scoring is deterministic per weight file, instance and sensor set).
`--pair NUM/DEN` adds the ratio of means with its paired bootstrap 95 % interval.

The two ways: the paper's baseline as its text describes it (a network that regresses from the
readings to the source alone: `models/transformer-circle-source-ot`, `-source-l2`) and the
fair one (both models learn from the field: `models/transformer-circle-n8192-3k`).

Usage:
  python benchmarks/table1.py --out reports/accuracy/table1-circle --resume \\
    --take reports/accuracy/data-size-circle.csv:cnwf@3000 \\
    --rows src=transformer:0:3000:runs/transformer-circle-source-ot/snapshots/step-003000.pt \\
    --pair cnwf@3000/src
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from data_size_curve import score  # noqa: E402  (the sibling script's scorer)

FIELDS = ["label", "model", "n_c", "step", "m", "instance", "w2_sq"]


def read(path: Path, label: str | None = None) -> list[dict]:
    rows = []
    with open(path) as fh:
        for r in csv.DictReader(fh):
            if label is not None and r["label"] != label:
                continue
            if "n_train" in r and int(r["n_train"]) != 8192:  # the data-size curve's other sizes
                continue
            rows.append(
                {
                    "label": r["label"],
                    "model": r["model"],
                    "n_c": int(r.get("n_c") or (32 if r["model"] == "cnwf" else 0)),
                    "step": int(r["step"]),
                    "m": int(r["m"]),
                    "instance": int(r["instance"]),
                    "w2_sq": float(r["w2_sq"]),
                }
            )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rows", default="", help="LABEL=MODEL:N_C:STEP:WEIGHTS,...")
    ap.add_argument("--take", action="append", default=[], metavar="CSV:LABEL")
    ap.add_argument("--pair", action="append", default=[], metavar="NUM/DEN")
    ap.add_argument("--scenario", default="circle")
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--m", default="20,100")
    ap.add_argument("--out", required=True)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument(
        "--figure",
        metavar="FLOOR_CSV",
        help="also plot OUT.png: W2^2 against n_c (CNWF rows), the transformers' bands, the "
        "projection floor of `coarse_floor.py`'s file and the --limit",
    )
    ap.add_argument(
        "--limit",
        default="",
        help="the exact posterior's W2^2 per m, M=VALUE,... (from reports/accuracy/limit.md)",
    )
    args = ap.parse_args()
    import torch

    from infotaxis_bench.stats import mean_interval, ratio_interval

    torch.set_num_threads(1)
    ms = tuple(int(v) for v in args.m.split(","))
    out = Path(args.out).with_suffix(".csv")
    rows = read(out) if args.resume and out.exists() else []
    have = {r["label"] for r in rows}
    for spec in args.take:
        path, _, label = spec.rpartition(":")
        if label not in have:
            rows += read(Path(path), label)
    for item in filter(None, args.rows.split(",")):
        label, _, rest = item.partition("=")
        model, n_c, step, path = rest.split(":", 3)
        if label in have:
            continue
        point = {"label": label, "model": model, "n_train": 8192, "step": int(step), "path": path}
        for r in score([point], args.n, ms, [], args.scenario):
            rows.append({**{k: r[k] for k in FIELDS if k in r}, "n_c": int(n_c)})
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=FIELDS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    tmp.replace(out)

    def values(label, m):
        v = {r["instance"]: r["w2_sq"] for r in rows if r["label"] == label and r["m"] == m}
        return np.array([v[i] for i in sorted(v)])

    labels = list(dict.fromkeys(r["label"] for r in rows))
    lines = [
        "| model | n_c | steps | " + " | ".join(f"W2² m = {m}" for m in ms) + " |",
        "|---|---|---|" + "---|" * len(ms),
    ]
    for label in labels:
        r0 = next(r for r in rows if r["label"] == label)
        cells = []
        for m in ms:
            mean, lo, hi, _ = mean_interval(values(label, m), nonnegative=True)
            cells.append(f"{mean:.3f} [{lo:.3f}, {hi:.3f}]")
        n_c = r0["n_c"] or "–"
        lines.append(f"| {label} | {n_c} | {r0['step']:,} | " + " | ".join(cells) + " |")
    if args.pair:
        lines += ["", "| ratio | m | ratio of means [paired 95 % interval] |", "|---|---|---|"]
        for pair in args.pair:
            num, _, den = pair.partition("/")
            for m in ms:
                r, lo, hi = ratio_interval(values(num, m), values(den, m))
                lines.append(f"| {num} / {den} | {m} | {r:.2f} [{lo:.2f}, {hi:.2f}] |")
    md = "\n".join(lines) + "\n"
    out.with_suffix(".md").write_text(md)
    print(md)
    if args.figure:
        limit = {
            int(k): float(v) for k, v in (i.split("=") for i in filter(None, args.limit.split(",")))
        }
        plot(rows, values, ms, Path(args.figure), limit, out.with_suffix(".png"), args.n)


def plot(rows, values, ms, floor_csv: Path, limit: dict, path: Path, n: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from infotaxis_bench.stats import mean_interval

    floor: dict = {}
    with open(floor_csv) as fh:
        for r in csv.DictReader(fh):
            floor.setdefault((r["basis"], int(r["n_c"])), []).append(float(r["w2_sq"]))
    labels = list(dict.fromkeys(r["label"] for r in rows))
    info = {r["label"]: r for r in rows}
    fig, axes = plt.subplots(1, len(ms), figsize=(6.2 * len(ms), 4.4), squeeze=False)
    for ax, m in zip(axes[0], ms, strict=True):
        stats = {lab: mean_interval(values(lab, m), nonnegative=True)[:3] for lab in labels}
        cnwf = sorted((info[lab]["n_c"], lab) for lab in labels if info[lab]["model"] == "cnwf")
        for k, lab in enumerate(lab for lab in labels if info[lab]["model"] != "cnwf"):
            mean, lo, hi = stats[lab]
            ax.axhspan(lo, hi, color=f"C{k + 1}", alpha=0.18)
            ax.axhline(mean, color=f"C{k + 1}", lw=1.2, label=f"{lab} (transformer)")
        for k, (P, lab) in enumerate(cnwf):
            mean, lo, hi = stats[lab]
            ax.errorbar([P * (1 + 0.04 * k)], [mean], [[mean - lo], [hi - mean]], fmt="o",
                        color="C0", capsize=3, label=f"{lab} (CNWF)")  # fmt: skip
        init = sorted((P, np.mean(v)) for (b, P), v in floor.items() if b == "init")
        if init:
            ax.plot(*zip(*init, strict=True), "k--", lw=1, label="floor: initial basis")
        for (b, P), v in floor.items():
            if b != "init":
                ax.plot([P], [np.mean(v)], "kx", ms=8, label=f"floor: {b} basis")
        if m in limit:
            ax.axhline(limit[m], color="k", lw=2, alpha=0.5, label="limit (exact@smc)")
        ax.set(xscale="log", yscale="log", xlabel="coarse functions n_c", ylabel="test W2²")
        ax.set_title(f"circle, m = {m}: {n} test instances (seed 2026)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
