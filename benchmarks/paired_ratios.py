"""Paired ratios of mean errors between entries of `evaluate` result files on the same test set.

Each evaluation is deterministic per instance, sensor set and held-out readings (all seeded per
instance and m), so files of separate runs on the same scenario, test seed, instance count and
sensor counts score identical inputs and can be paired instance by instance.

    python benchmarks/paired_ratios.py runs/posterior-circle-all.nc runs/posterior-circle-refined.nc \\
        --pair cref:post_mean_w2_sq/transformer:w2_sq --pair cref:post_mean_w2_sq/cnwf:w2_sq

A `--pair NUM/DEN` names `LABEL:VARIABLE` on each side (`w2_sq`: the point estimate,
`post_mean_w2_sq`: the posterior mean of `--draws`). Prints the mean of each side and the
ratio of means with its paired bootstrap 95 % interval, per m, as a markdown table.

Backs the ratio columns of `reports/benchmarks-history/2026-12-13.md`, "Physics-refined posterior" (the test-set and
100-instance tables; each names its command).
"""

from __future__ import annotations

import argparse

import xarray as xr

from infotaxis_bench.evaluation import mismatched_test_sets
from infotaxis_bench.reports.tables import ratio_interval


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("files", nargs="+")
    ap.add_argument("--pair", action="append", required=True, metavar="LABEL:VAR/LABEL:VAR")
    args = ap.parse_args()
    sets = [xr.load_dataset(f) for f in args.files]
    ref = sets[0]
    for ds, path in zip(sets[1:], args.files[1:], strict=True):
        why = mismatched_test_sets(ref, ds)
        if why:
            raise SystemExit(f"{path} does not pair with {args.files[0]}: {why}")

    def values(spec: str):
        label, _, var = spec.partition(":")
        for ds in sets:
            if label in list(map(str, ds.model.values)) and var in ds:
                return ds[var].sel(model=label)
        raise SystemExit(f"no file holds {var!r} for model {label!r}")

    ms = list(ref["m"].values)
    print(
        f"{ref.attrs['scenario']}, {ref.sizes['test']} test instances (seed {ref.attrs['test_seed']})\n"
    )
    print("| numerator | denominator | m | mean num | mean den | ratio [95 % CI] |")
    print("|---|---|---|---|---|---|")
    for pair in args.pair:
        num_spec, _, den_spec = pair.partition("/")
        num, den = values(num_spec), values(den_spec)
        for j, m in enumerate(ms):
            a, b = num.isel(m=j).values, den.isel(m=j).values
            r, lo, hi = ratio_interval(a, b)
            print(
                f"| {num_spec} | {den_spec} | {m} | {a.mean():.4g} | {b.mean():.4g} | "
                f"{r:.2f} [{lo:.2f}, {hi:.2f}] |"
            )


if __name__ == "__main__":
    main()
