"""Are the sites BALD picks with the CNWF less informative, or is the CNWF worse at reading them?

Takes the readings each arm of a stored circle study collected up to iteration K (positions and
noisy measurements) and scores estimators on the same readings: the exact-physics reference
posterior mean, the shipped CNWF's deterministic estimate, the same for any further CNWF
checkpoints (`--checkpoint LABEL=PATH`, e.g. one trained with `--sensor-layout mixed`), and,
with `--refined`, the mean of each CNWF's `refined` posterior (8 x 4 draws). If the exact
reference does as well on BALD's readings as on random ones but a CNWF does worse, the
information is in the readings and that CNWF fails to use it.

    python benchmarks/diag_bald_sites.py runs/paper/bald_vs_variance-cnwf.nc 8 128 \\
        [--checkpoint mixed=runs/cnwf-circle-mixed/best.pt] [--refined]

Backs two recorded tables in `reports/benchmarks-history/2026-12-13.md`, each named there with its command: "BALD on the
calibrated CNWF predictive" (the plain run) and "Physics-refined posterior", paragraph
"Reading the paper study's sites again" (`--checkpoint mixed=... --refined`).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
import xarray as xr

from infotaxis_bench.evaluation import W2_SUPPORT_TOL, _exact, _learned
from infotaxis_bench.metrics import cost_matrix, w2_squared
from infotaxis_bench.models import load_surrogate
from infotaxis_bench.posteriors import get_posterior
from infotaxis_bench.reports.tables import mean_interval
from infotaxis_bench.scenarios import get_scenario
from infotaxis_bench.sensing import Observations


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("path")
    ap.add_argument("k", type=int)
    ap.add_argument("n", type=int)
    ap.add_argument("--checkpoint", action="append", default=[], metavar="LABEL=PATH")
    ap.add_argument("--refined", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    sc = get_scenario("circle")
    dom = sc.domain
    C = cost_matrix(dom.points)
    exact = load_surrogate("exact", sc)
    cnwfs = {"cnwf": load_surrogate("cnwf", sc)}
    for item in args.checkpoint:
        label, _, path = item.partition("=")
        cnwfs[label] = load_surrogate("cnwf", sc, checkpoint=path)
    refined = get_posterior("refined")
    ds = xr.load_dataset(args.path)
    labels = list(map(str, ds.label.values))
    F = ds.true_source.values
    k, n = args.k, args.n

    def w2(f, i):
        return np.sqrt(w2_squared(f, F[i], dom.points, dom.weights, C, W2_SUPPORT_TOL))

    names = ["exact"] + [
        f"{c}{suffix}" for c in cnwfs for suffix in ([""] + (["+refined"] if args.refined else []))
    ]
    print("| readings of arm | " + " | ".join(names) + " | stored study estimate |")
    print("|---" * (len(names) + 2) + "|")
    res = {}
    for arm in ("bald", "random", "variance"):
        if arm not in labels:
            continue
        a = labels.index(arm)
        obs = [
            Observations(
                ds.position.values[a, t, : k + 1].reshape(-1, 2),
                ds.measurement.values[a, t, : k + 1].reshape(-1),
                sc.sigma,
            )
            for t in range(n)
        ]
        est = {"exact": _exact(exact, sc, obs, F[:n])[0]}
        for c, model in cnwfs.items():
            est[c] = _learned(model, obs, F[:n])[0]
            if args.refined:
                est[f"{c}+refined"] = np.array(
                    [
                        refined.sample(model, o, 8, 4, np.random.default_rng([0, t])).mean_source
                        for t, o in enumerate(obs)
                    ]
                )
        res[arm] = {q: np.array([w2(est[q][i], i) for i in range(n)]) for q in names}
        cells = " | ".join(f"{res[arm][q].mean():.3f}" for q in names)
        print(f"| {arm} | {cells} | {ds.w2.values[a, :n, k].mean():.3f} |", flush=True)
    print("\nW2 on BALD's readings minus on random's (95 % t-interval):")
    for q in names:
        m, lo, hi, _ = mean_interval(res["bald"][q] - res["random"][q])
        print(f"| {q} | {m:+.3f} [{lo:+.3f}, {hi:+.3f}] |")
    for q in names[2:]:
        for arm in res:
            m, lo, hi, _ = mean_interval(res[arm][q] - res[arm]["cnwf"])
            print(f"{q} - cnwf on {arm}'s readings: {m:+.3f} [{lo:+.3f}, {hi:+.3f}]")


if __name__ == "__main__":
    main()
