"""How far every model is from the limit: `reports/accuracy/limit.md` from `bench_accuracy` runs
that include `exact@smc` (with `--draws`, for the single-draw and barycenter columns).

Per geometry and m: the W2^2 of each model's point estimate (mean and 95 % t interval), the
SMC posterior's three point estimates (posterior mean, expected W2^2 of a single draw, the W2
barycenter of the draws), the ratio of the SMC mean to the best learned model (paired
bootstrap), and whether the barycenter is no worse than every model (the paired difference
`model - barycenter`, 95 % t interval; a model significantly below the barycenter is flagged).

Usage: python benchmarks/smc_limit_table.py runs/accuracy-smc-circle.nc runs/accuracy-smc-hallway.nc
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import xarray as xr

from infotaxis_bench.paths import atomic_write
from infotaxis_bench.reports.tables import mean_interval, ratio_interval

LEARNED = ("cnwf", "transformer")


def _fmt(v) -> str:
    m, lo, hi, _ = mean_interval(np.asarray(v, float))
    return f"{float(m):.4f} ± {float(hi - m):.4f}"


def section(ds: xr.Dataset) -> list[str]:
    sc = ds.attrs["scenario"]
    models = [str(v) for v in ds["model"].values]
    others = [k for k in models if k != "exact@smc"]
    head = " | ".join(others)
    lines = [
        f"## {sc}: {ds.sizes['test']} test instances (seed {ds.attrs['test_seed']})",
        "",
        "W2² of each point estimate, mean ± 95 % t half-width. SMC: the posterior mean, the "
        "expected W2² of one draw, and the W2 barycenter of the draws.",
        "",
        f"| m | {head} | SMC mean | SMC single draw | SMC barycenter | SMC mean / best learned |",
        "|---|" + "---|" * (len(others) + 4),
    ]
    flags = []
    for m in ds["m"].values:
        sel = ds.sel(m=m)
        smc = sel.w2_sq.sel(model="exact@smc").values
        learned = [k for k in LEARNED if k in models]
        best = min(learned, key=lambda k: float(np.nanmean(sel.w2_sq.sel(model=k).values)))
        r, lo, hi = ratio_interval(smc, sel.w2_sq.sel(model=best).values)
        cells = [_fmt(sel.w2_sq.sel(model=k).values) for k in others]
        single = sel.post_w2_sq.sel(model="exact@smc").values
        bary = sel.bary_w2_sq.sel(model="exact@smc").values
        lines.append(
            f"| {m} | " + " | ".join(cells) + f" | {_fmt(smc)} | {_fmt(single)} | {_fmt(bary)} | "
            f"{r:.3f} [{lo:.3f}, {hi:.3f}] ({best}) |"
        )
        for k in others:
            d = sel.w2_sq.sel(model=k).values - bary
            dm, dlo, dhi, _ = mean_interval(d)
            if dhi < 0:
                flags.append(
                    f"- m = {m}: `{k}` beats the SMC barycenter by {-dm:.4f} "
                    f"[{-dhi:.4f}, {-dlo:.4f}] (paired)."
                )
    lines += [""]
    lines += flags or [
        "No model beats the SMC barycenter at any m (paired 95 % intervals of model − "
        "barycenter; none lies below 0)."
    ]
    return lines


def main(paths: list[str]) -> None:
    out = [
        "# How far from the limit",
        "",
        "The limit is the exact posterior of the scenario's own prior and physics, sampled by "
        "SMC (`exact@smc`, [docs/smc.md](../../docs/smc.md)). Test instances are drawn from that "
        "prior, so the W2 barycenter of the exact posterior is the Bayes-optimal estimate for "
        "W2² loss. `exact` is the Gaussian-prior reference; `cnwf` and `transformer` are the "
        "shipped learned models. The same instances and sensor sets for every column.",
        "",
        "Commands, per geometry S: `python benchmarks/bench_accuracy.py --scenario S "
        "--models cnwf,transformer,exact` (no draws), and `... --models exact@smc --draws 32,1` "
        "run in parts of the test set side by side (`--first`, `--stored`, `--extend`, "
        "`--parts`), joined instance by instance and with the first run (`--append`): "
        "evaluation is deterministic per instance and sensor set, so the parts score exactly "
        "what one run would (`tests/test_smc.py` checks it). Then "
        f"`python benchmarks/smc_limit_table.py {' '.join(paths)}`.",
        "",
    ]
    for p in paths:
        with xr.open_dataset(p) as ds:
            out += section(ds.load()) + [""]
    text = "\n".join(out)
    md = Path("reports/accuracy/limit.md")
    atomic_write(md, lambda tmp: Path(tmp).write_text(text))
    print(text)


if __name__ == "__main__":
    main(sys.argv[1:])
