"""The paper's headline figures, computed from stored results of the four paper studies.

Reads result files written by `infotaxis-bench run studies/NAME.py --out ...` and prints, in
markdown, each measured figure next to the paper's claim:

* bald_vs_variance: W2 after 1 BALD iteration minus W2 after 5 variance iterations (paired over
  trials, 95 % t-interval), and the first iteration at which the variance arm's mean reaches
  BALD's one-iteration mean (paper: variance needs 5 iterations).
* gradient_ascent: mean per-trial error reduction 1 - W2[k]/W2[0] after 15 sampling locations
  (k = 2) and after three adaptive moves (k = 3) (paper: 86 % in three iterations).
* distributed: gossip per-robot error against the centralised error per iteration, and the
  knowledge fraction at lag 0 and at the largest lag (paper: ~50 % at lag 0, nearly all at
  lag 9).
* hallway_global: BALD vs variance per iteration from the ill-posed start.

Usage: python benchmarks/paper_summary.py KIND=PATH.nc [KIND=PATH.nc ...]
       (KIND one of bald_vs_variance, gradient_ascent, distributed, hallway_global)

Backs the headline figures of `reports/paper/README.md`, sections 1-4 (its command block
names this script).
"""

from __future__ import annotations

import sys

import numpy as np
import xarray as xr

from infotaxis_bench.reports.tables import mean_interval


def _ci(values) -> str:
    mean, lo, hi, k = mean_interval(np.asarray(values, float))
    return f"{float(mean):.3f} [{float(lo):.3f}, {float(hi):.3f}] (n = {k})"


def _w2(ds, label):
    return ds["w2"].isel(arm=[str(v) for v in ds["label"].values].index(label))


def _setup(ds) -> str:
    cfg = ds.attrs.get("config", "")
    import json

    c = json.loads(cfg) if cfg else {}
    surrogates = sorted({str(v) for v in ds["surrogate"].values})
    posteriors = sorted({str(v) for v in ds["posterior"].values})
    return (
        f"{ds.sizes['trial']} trials, {ds.sizes['iteration'] - 1} iterations, "
        f"{ds.sizes['robot']} robots, surrogate {', '.join(surrogates)} "
        f"({', '.join(posteriors)}), S = {c.get('n_source')}, T = {c.get('n_field')}, "
        f"seed {ds.attrs.get('seed')}"
    )


def per_iteration(ds) -> list[str]:
    labels = [str(v) for v in ds["label"].values]
    rows = ["| iteration | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
    for k in range(ds.sizes["iteration"]):
        cells = []
        for lab in labels:
            mean, lo, hi, _ = mean_interval(_w2(ds, lab).isel(iteration=k).values)
            cells.append(f"{float(mean):.3f} ± {float(hi - mean):.3f}")
        rows.append(f"| {k} | " + " | ".join(cells) + " |")
    return rows


def bald_vs_variance(ds) -> list[str]:
    b1 = _w2(ds, "bald").isel(iteration=1).values
    out = [f"Setup: {_setup(ds)}.", ""]
    out += per_iteration(ds)
    v = _w2(ds, "variance")
    target = float(np.nanmean(b1))
    reach = next(
        (
            k
            for k in range(ds.sizes["iteration"])
            if float(np.nanmean(v.isel(iteration=k))) <= target
        ),
        None,
    )
    out += ["", f"- BALD(1) − variance(5), paired: {_ci(b1 - v.isel(iteration=5).values)}"]
    if "random" in [str(x) for x in ds["label"].values]:
        r = _w2(ds, "random")
        out.append(f"- BALD(1) − random(1), paired: {_ci(b1 - r.isel(iteration=1).values)}")
        last = ds.sizes["iteration"] - 1
        out.append(
            f"- BALD({last}) − variance({last}), paired: "
            f"{_ci(_w2(ds, 'bald').isel(iteration=last).values - v.isel(iteration=last).values)}"
        )
        out.append(
            f"- BALD({last}) − random({last}), paired: "
            f"{_ci(_w2(ds, 'bald').isel(iteration=last).values - r.isel(iteration=last).values)}"
        )
        for k in range(2, last):
            d = _w2(ds, "bald").isel(iteration=k).values - r.isel(iteration=k).values
            out.append(f"  - BALD({k}) − random({k}): {_ci(d)}")
    if "bald-joint" in [str(x) for x in ds["label"].values]:
        j = _w2(ds, "bald-joint")
        last = ds.sizes["iteration"] - 1
        for k in (1, 2, last):
            d = j.isel(iteration=k).values - _w2(ds, "bald").isel(iteration=k).values
            out.append(f"- joint batch rule − BALD at k = {k}, paired: {_ci(d)}")
    out.append(
        f"- first iteration at which the variance mean reaches BALD's one-iteration mean "
        f"({target:.3f}): {reach if reach is not None else 'never within the run'}"
    )
    return out


def gradient_ascent(ds) -> list[str]:
    out = [f"Setup: {_setup(ds)}.", ""]
    out += per_iteration(ds)
    out.append("")
    for lab in [str(v) for v in ds["label"].values]:
        w = _w2(ds, lab)
        for k, what in ((2, "15 sampling locations"), (3, "three adaptive moves")):
            if k < ds.sizes["iteration"]:
                red = 1.0 - w.isel(iteration=k).values / w.isel(iteration=0).values
                out.append(f"- {lab}: error reduction after {what} (k = {k}): {_ci(red)}")
    labels = [str(v) for v in ds["label"].values]
    if "bald" in labels and "random" in labels:
        last = ds.sizes["iteration"] - 1
        d = (
            _w2(ds, "bald").isel(iteration=last).values
            - _w2(ds, "random").isel(iteration=last).values
        )
        out.append(f"- bald − random W2 at k = {last}, paired: {_ci(d)}")
    return out


def _working(ds, arm: int) -> np.ndarray:
    """`(robot,)` bool: robots that still sense at the last iteration in every trial of `arm`
    (a failed robot's readings are NaN from its failure on)."""
    meas = ds["measurement"].isel(arm=arm, iteration=-1).values  # (trial, robot)
    return np.all(np.isfinite(meas), axis=0)


def distributed(ds) -> list[str]:
    labels = [str(v) for v in ds["label"].values]
    c = labels.index("centralised")
    out = [f"Setup: {_setup(ds)}.", ""]
    for lab in [x for x in labels if x.startswith("gossip")]:
        g = labels.index(lab)
        alive = _working(ds, g)
        out += [
            f"**{lab}** (per-robot W2 over the robots still working at the end: "
            f"{', '.join(str(i) for i in np.flatnonzero(alive))}):",
            "",
        ]
        out += ["| iteration | centralised W2 | per-robot W2 | per-robot − centralised (paired) |"]
        out += ["|---|---|---|---|"]
        for k in range(ds.sizes["iteration"]):
            cen = ds["w2"].isel(arm=c, iteration=k).values
            rob = ds["w2_robot"].isel(arm=g, iteration=k).values[:, alive]  # (trial, robot)
            out.append(f"| {k} | {_ci(cen)} | {_ci(rob.ravel())} | {_ci(rob.mean(1) - cen)} |")
        if not alive.all():
            dead = ds["w2_robot"].isel(arm=g, iteration=-1).values[:, ~alive]
            out.append(f"| failed robot(s), last iteration | | {_ci(dead.ravel())} | |")
        kn = ds["knowledge"].isel(arm=g)  # (trial, robot, lag)
        out += [
            "",
            "| lag | knowledge fraction (mean over trials and working robots) |",
            "|---|---|",
        ]
        for j in range(ds.sizes["lag"]):
            out.append(f"| {j} | {_ci(kn.isel(lag=j).values[:, alive].ravel())} |")
        out.append("")
    return out


def hallway_global(ds) -> list[str]:
    out = [f"Setup: {_setup(ds)}.", ""]
    out += per_iteration(ds)
    last = ds.sizes["iteration"] - 1
    b, v = _w2(ds, "bald"), _w2(ds, "variance")
    out += [
        "",
        f"- BALD − variance at k = 1, paired: {_ci(b.isel(iteration=1).values - v.isel(iteration=1).values)}",
        f"- BALD − variance at k = {last}, paired: {_ci(b.isel(iteration=last).values - v.isel(iteration=last).values)}",
        f"- BALD error reduction 1 − W2[{last}]/W2[0]: {_ci(1 - b.isel(iteration=last).values / b.isel(iteration=0).values)}",
    ]
    if "random" in [str(x) for x in ds["label"].values]:
        r = _w2(ds, "random")
        for k in (1, 3, last):
            d = b.isel(iteration=k).values - r.isel(iteration=k).values
            out.append(f"- BALD − random at k = {k}, paired: {_ci(d)}")
    return out


KINDS = {
    "bald_vs_variance": bald_vs_variance,
    "gradient_ascent": gradient_ascent,
    "distributed": distributed,
    "hallway_global": hallway_global,
}


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__)
        return 2
    for item in argv:
        kind, _, path = item.partition("=")
        if kind not in KINDS or not path:
            print(f"expected KIND=PATH with KIND in {sorted(KINDS)}, got {item!r}", file=sys.stderr)
            return 2
        with xr.open_dataset(path) as ds:
            lines = KINDS[kind](ds.load())
        print(f"### {kind} (`{path}`)\n")
        print("\n".join(lines))
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
