"""How far is the paper's method from the limit: closed-loop W2 per iteration of CNWF-BALD
(the shipped CNWF with MC dropout) next to BALD, variance and random on the exact posterior
(`exact@smc`), on the same trials.

Reads the result of `studies/bald_vs_variance_smc.py` (arms bald, variance, random, ...; or
its BALD arm alone, `infotaxis-bench run studies/bald_vs_variance_smc.py --arms bald`) and
the result of `studies/cnwf_bald.py` (arm cnwf-bald), and with `--learned` the result of
`studies/cnwf_smc_bald.py` (BALD, variance, random on `cnwf@smc`: the learned physics with exact
inference, which splits the gap into the learned physics' and the amortised inference's
parts). The studies share scenario, seed, team, start rule and iteration count, so trial i
has the same instance and starting positions in all; the script checks that the stored true
sources agree before pairing. Prints a markdown table (mean W2 per iteration with 95 % t
intervals, and the paired ratios of trial means with bootstrap intervals) and writes the
figure.

    python benchmarks/limit_gap.py SMC.nc CNWF.nc [--learned CNWF_SMC.nc[,MORE.nc]] --out FIGURE.png

Backs `reports/paper/limit_gap.png`, `limit_gap-v3.png` and `limit_gap-learned.png` and their
tables in `reports/paper/README.md`, section 5 ("How far is the paper's method from the
limit", which names the commands).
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


def _load(path):
    with xr.open_dataset(path) as ds:
        return ds.load()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("smc", help="result of studies/bald_vs_variance_smc.py")
    ap.add_argument("cnwf", help="result of studies/cnwf_bald.py")
    ap.add_argument(
        "--learned",
        default=None,
        help="result of studies/cnwf_smc_bald.py (BALD, variance, random on cnwf@smc; or a "
        "comma list of files holding its arms, BALD among them): adds its arms and the two gaps (cnwf@smc-BALD / SMC-BALD, CNWF-BALD / cnwf@smc-BALD)",
    )
    ap.add_argument(
        "--cnwf-random",
        default=None,
        help="random placement on the CNWF (`infotaxis-bench run studies/bald_vs_variance_smc.py "
        "--arms random --surrogate cnwf --draws 16,8`): adds its curve and CNWF-BALD / "
        "CNWF-random (does the paper's acquisition beat random placement on its own posterior?)",
    )
    ap.add_argument("--out", default="reports/paper/limit_gap.png")
    args = ap.parse_args()
    files = {"smc": _load(args.smc), "cnwf": _load(args.cnwf)}
    for i, path in enumerate(args.learned.split(",") if args.learned else []):
        files[f"learned{i}"] = _load(path)
    if args.cnwf_random:
        files["cnwf_random"] = _load(args.cnwf_random)
    n = min(ds.sizes["trial"] for ds in files.values())
    ts = files["smc"]["true_source"].values[:n]
    for key, ds in files.items():
        tc = ds["true_source"].values[:n]
        if ts.shape != tc.shape or not np.allclose(ts, tc):
            raise SystemExit(
                f"{key}: the files do not hold the same instances trial by trial "
                "(same scenario, seed and trial order are needed)"
            )
    paper, limit = "CNWF-BALD (paper's method)", "BALD on exact@smc"
    curves = {
        paper: _arm(files["cnwf"], "cnwf-bald")[:n],
        limit: _arm(files["smc"], "bald")[:n],
    }
    # the SMC file may hold the BALD arm alone (`run ... --arms bald`)
    smc_labels = {str(v) for v in files["smc"]["label"].values}
    for acq in ("variance", "random"):
        if acq in smc_labels:
            curves[f"{acq} on exact@smc"] = _arm(files["smc"], acq)[:n]
    gaps = [(paper, limit, "CNWF-BALD / SMC-BALD")]
    if "cnwf_random" in files:
        curves["random on the CNWF"] = _arm(files["cnwf_random"], "random")[:n]
        gaps.append((paper, "random on the CNWF", "CNWF-BALD / CNWF-random"))
    # the cnwf@smc arms, from one file or several (`run ... --arms bald`, then the others)
    learned = {}
    for key, ds in files.items():
        if key.startswith("learned"):
            for lab in (str(v) for v in ds["label"].values):
                if lab in learned:
                    raise SystemExit(f"--learned: arm {lab!r} is in more than one file")
                learned[lab] = _arm(ds, lab)[:n]
    if learned:
        if "bald" not in learned:
            raise SystemExit(f"--learned: no BALD arm (arms: {', '.join(learned)})")
        for acq in ("bald", "variance", "random"):
            if acq in learned:
                curves[f"{acq if acq != 'bald' else 'BALD'} on cnwf@smc"] = learned[acq]
        gaps += [
            ("BALD on cnwf@smc", limit, "cnwf@smc-BALD / SMC-BALD (learned physics)"),
            (paper, "BALD on cnwf@smc", "CNWF-BALD / cnwf@smc-BALD (amortised inference)"),
        ]
    its = np.arange(files["smc"].sizes["iteration"])
    print(f"{n} paired trials.\n")
    head = " | ".join(curves) + " | " + " | ".join(g[2] for g in gaps)
    print(f"| iteration | {head} |")
    print("|---|" + "---|" * (len(curves) + len(gaps)))
    for k in its:
        cells = []
        for v in curves.values():
            m, lo, hi, _ = mean_interval(v[:, k])
            cells.append(f"{float(m):.3f} [{float(lo):.3f}, {float(hi):.3f}]")
        for a, b, _ in gaps:
            r, rlo, rhi = ratio_interval(curves[a][:, k], curves[b][:, k])
            cells.append(f"{r:.1f} [{rlo:.1f}, {rhi:.1f}]")
        print(f"| {k} | " + " | ".join(cells) + " |")
    fig, axes = _figure(1, 1, size=(6.2, 4.2))
    ax = axes[0, 0]
    styles = ["-o", "-s", "--^", ":v", "-D", "--x", ":+"]
    for (lab, v), style in zip(curves.items(), styles, strict=False):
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
