"""The three batch rules of `global_waypoint` on the exact posterior, paired trial by trial:
the exclusion radius ("bald") and the joint information ("bald-joint") from the result of
`studies/bald_vs_variance_smc.py`, and the fantasised rule ("bald-fantasize") from the result
of `studies/bald_fantasize_smc.py` (same seed, scenario, team and starts, so trial i is the
same instance in both; checked on the stored true sources).

    python benchmarks/batch_rules.py BVV_SMC.nc FANTASIZE.nc

Backs the batch-rule paragraphs of `reports/paper/README.md`, section 1 ("BALD vs variance"),
which name this command.
"""

from __future__ import annotations

import sys

import numpy as np
import xarray as xr

from infotaxis_bench.stats import mean_interval


def _arm(ds, label):
    labels = [str(v) for v in ds["label"].values]
    return ds["w2"].isel(arm=labels.index(label)).values, ds["wall_time"].isel(
        arm=labels.index(label)
    ).sum("iteration").values


def main(argv) -> int:
    if len(argv) != 2:
        print(__doc__)
        return 2
    with xr.open_dataset(argv[0]) as a, xr.open_dataset(argv[1]) as b:
        bvv, fan = a.load(), b.load()
    n = min(bvv.sizes["trial"], fan.sizes["trial"])
    if not np.allclose(bvv["true_source"].values[:n], fan["true_source"].values[:n]):
        raise SystemExit("the two files do not hold the same instances trial by trial")
    arms = {lab: _arm(bvv, lab) for lab in ("bald", "bald-joint")}
    arms["bald-fantasize"] = _arm(fan, "bald-fantasize")
    base = arms["bald"][0][:n]
    print(f"{n} paired trials.\n")
    print(
        "| batch rule | W2 at k = 1 | k = 8 | minus exclusion radius, k = 1 | k = 8 | s per trial |"
    )
    print("|---|---|---|---|---|---|")
    for lab, (w, t) in arms.items():
        w = w[:n]
        cells = []
        for k in (1, -1):
            m, lo, hi, _ = mean_interval(w[:, k])
            cells.append(f"{float(m):.3f} [{float(lo):.3f}, {float(hi):.3f}]")
        for k in (1, -1):
            m, lo, hi, _ = mean_interval(w[:, k] - base[:, k])
            cells.append(f"{float(m):+.3f} [{float(lo):+.3f}, {float(hi):+.3f}]")
        print(f"| {lab} | " + " | ".join(cells) + f" | {np.mean(t[:n]):.1f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
