"""Are the sites BALD picks with the CNWF less informative, or is the CNWF worse at reading them?

Takes the readings each arm of a stored circle study collected up to iteration K (positions and
noisy measurements) and scores two estimators on the same readings: the exact-physics
reference posterior mean and the shipped CNWF's deterministic estimate. If the exact reference
does as well on BALD's readings as on random ones but the CNWF does worse, the information is in
the readings and the learned encoder fails to use it.

    python benchmarks/diag_bald_sites.py runs/paper/bald_vs_variance-cnwf.nc 8 128
"""

from __future__ import annotations

import sys

import numpy as np
import torch
import xarray as xr

from infotaxis_bench.evaluation import W2_SUPPORT_TOL, _exact, _learned
from infotaxis_bench.metrics import cost_matrix, w2_squared
from infotaxis_bench.models import load_surrogate
from infotaxis_bench.reports.tables import mean_interval
from infotaxis_bench.scenarios import get_scenario
from infotaxis_bench.sensing import Observations


def main(path: str, k: int, n: int) -> None:
    torch.set_num_threads(1)
    sc = get_scenario("circle")
    dom = sc.domain
    C = cost_matrix(dom.points)
    exact, cnwf = load_surrogate("exact", sc), load_surrogate("cnwf", sc)
    ds = xr.load_dataset(path)
    labels = list(map(str, ds.label.values))
    F = ds.true_source.values

    def w2(f, i):
        return np.sqrt(w2_squared(f, F[i], dom.points, dom.weights, C, W2_SUPPORT_TOL))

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
        fe = _exact(exact, sc, obs, F[:n])[0]
        fc = _learned(cnwf, obs, F[:n])[0]
        res[arm] = (
            np.array([w2(fe[i], i) for i in range(n)]),
            np.array([w2(fc[i], i) for i in range(n)]),
        )
        print(
            f"| {arm} | {res[arm][0].mean():.3f} | {res[arm][1].mean():.3f} | "
            f"{ds.w2.values[a, :n, k].mean():.3f} |",
            flush=True,
        )
    for q, name in ((0, "exact reference"), (1, "CNWF (deterministic)")):
        m, lo, hi, _ = mean_interval(res["bald"][q] - res["random"][q])
        print(f"{name}: W2 on BALD's readings - on random's = {m:+.3f} [{lo:+.3f}, {hi:+.3f}]")


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), int(sys.argv[3]))
