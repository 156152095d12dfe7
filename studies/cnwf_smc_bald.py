"""BALD, variance and random on `cnwf@smc` (the shipped CNWF's learned forward map, exact
inference over the sources) on the trials of `bald_vs_variance_smc.py`.

It separates, in the closed loop, the learned physics from the learned inference: the same
acquisitions as on `exact@smc` (exact physics, exact inference) and as CNWF-BALD
(`cnwf_bald.py`: learned physics, amortised inference with MC dropout). Same scenario, seed,
team, starts and iteration count as those two studies, so trial i has the same true sources
and starting positions in all three; `benchmarks/limit_gap.py --learned` pairs them. S = 16
source draws, each exact under the learned map, so T = 1 (its field noise is the fitted
`sqrt(sigma^2 + tau^2)`, the discrepancy independent per reading: `discrepancy="white"`).

    infotaxis-bench run studies/cnwf_smc_bald.py --executor processes --out cnwf-smc-bald.nc
"""

from __future__ import annotations

from infotaxis_bench.studies import Arm, Study

# the discrepancy independent per reading, as the committed figure was made (2026-12-18);
# the correlated discrepancy, the default since, calibrates better (`docs/smc.md`)
learned = dict(
    surrogate="cnwf",
    posterior="smc",
    posterior_config={"discrepancy": "white"},
    controller="global_waypoint",
)

study = Study(
    name="cnwf_smc_bald",
    scenario="circle",
    arms=[
        Arm("bald", acquisition="bald", **learned),
        Arm("variance", acquisition="variance", **learned),
        Arm("random", acquisition="random", **learned),
    ],
    n_robots=5,
    n_iterations=8,
    n_trials=128,
    seed=0,
    init="uniform",
    n_source=16,
    n_field=1,
)
