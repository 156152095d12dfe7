"""How far is the paper's method from the limit: closed-loop W2 per iteration of CNWF-BALD
(the shipped CNWF with MC dropout) next to BALD, variance and random on the exact posterior
(`exact@smc`), on the same trials.

Reads the result of `studies/bald_vs_variance_smc.py` (arms bald, variance, random, ...) and
the result of `studies/cnwf_bald.py` (arm cnwf-bald). Both studies share scenario, seed, team,
start rule and iteration count, so trial i has the same instance and starting positions in
both; the script checks that the stored true sources agree before pairing. Prints a markdown
table (mean W2 per iteration with 95 % t intervals, the paired ratio CNWF-BALD / SMC-BALD of
trial means) and writes the figure.

    python benchmarks/limit_gap.py SMC.nc CNWF.nc --out reports/paper/limit_gap.png

Backs `reports/paper/limit_gap.png` and its table in `reports/paper/README.md`, section 5
("How far is the paper's method from the limit", which names this command).
"""

from __future__ import annotations

import argparse

import numpy as np
import xarray as xr

from infotaxis_bench.reports.plotting import _figure, png_bytes
from infotaxis_bench.reports.tables import mean_interval, ratio_interval


def _arm(ds, label):
    labels = [str(v) for v in ds["label"].values]
    if label not in labels:
        raise SystemExit(f"{label!r} is not an arm of this file (arms: {', '.join(labels)})")
    return ds["w2"].isel(arm=labels.index(label)).values  # (trial, iteration)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("smc", help="result of studies/bald_vs_variance_smc.py")
    ap.add_argument("cnwf", help="result of studies/cnwf_bald.py")
    ap.add_argument("--out", default="reports/paper/limit_gap.png")
    args = ap.parse_args()
    with xr.open_dataset(args.smc) as a, xr.open_dataset(args.cnwf) as b:
        smc, cnwf = a.load(), b.load()
    n = min(smc.sizes["trial"], cnwf.sizes["trial"])
    ts, tc = smc["true_source"].values[:n], cnwf["true_source"].values[:n]
    if ts.shape != tc.shape or not np.allclose(ts, tc):
        raise SystemExit("the two files do not hold the same instances trial by trial")
    curves = {
        "CNWF-BALD (paper's method)": _arm(cnwf, "cnwf-bald")[:n],
        "BALD on exact@smc": _arm(smc, "bald")[:n],
        "variance on exact@smc": _arm(smc, "variance")[:n],
        "random on exact@smc": _arm(smc, "random")[:n],
    }
    its = np.arange(smc.sizes["iteration"])
    print(f"{n} paired trials.\n")
    print("| iteration | " + " | ".join(curves) + " | CNWF-BALD / SMC-BALD (ratio of means) |")
    print("|---|" + "---|" * (len(curves) + 1))
    for k in its:
        cells = []
        for v in curves.values():
            m, lo, hi, _ = mean_interval(v[:, k])
            cells.append(f"{float(m):.3f} [{float(lo):.3f}, {float(hi):.3f}]")
        r, rlo, rhi = ratio_interval(
            curves["CNWF-BALD (paper's method)"][:, k], curves["BALD on exact@smc"][:, k]
        )
        print(f"| {k} | " + " | ".join(cells) + f" | {r:.1f} [{rlo:.1f}, {rhi:.1f}] |")
    fig, axes = _figure(1, 1, size=(6.2, 4.2))
    ax = axes[0, 0]
    for (lab, v), style in zip(curves.items(), ["-o", "-s", "--^", ":v"], strict=True):
        m, lo, hi, _ = mean_interval(v, axis=0)
        (line,) = ax.plot(its, m, style, label=lab, ms=4)
        ax.fill_between(its, lo, hi, color=line.get_color(), alpha=0.18, lw=0)
    ax.set_yscale("log")
    ax.set_xlabel("iteration (0 = after the initial measurements)")
    ax.set_ylabel("W2(posterior-mean source, true source)")
    ax.set_title(
        f"Circle, 5 robots, global waypoint; mean of {n} paired trials, 95 % band", fontsize=10
    )
    ax.legend(frameon=False, fontsize=8)
    with open(args.out, "wb") as f:
        f.write(png_bytes(fig))
    print(f"\nfigure: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
