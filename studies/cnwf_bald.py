"""The paper's method, CNWF-BALD (the shipped CNWF surrogate with MC dropout), on the trials of
`bald_vs_variance_smc.py`: how far is it from BALD on the exact posterior?

Same scenario, seed, team, starts and iteration count as `bald_vs_variance_smc.py` (and
`bald_vs_variance.py`), so trial i has the same true sources and starting positions in all
three; `benchmarks/limit_gap.py` pairs this file's trials with the SMC study's and checks
that the true sources agree. S = 16 source draws, T = 8 field draws (as in
`bald_vs_variance.py`).

    infotaxis-bench run studies/cnwf_bald.py --executor processes --out cnwf-bald.nc
"""

from __future__ import annotations

from infotaxis_bench.studies import Arm, Study

study = Study(
    name="cnwf_bald",
    scenario="circle",
    arms=[Arm("cnwf-bald", surrogate="cnwf", acquisition="bald", controller="global_waypoint")],
    n_robots=5,
    n_iterations=8,
    n_trials=128,
    seed=0,
    init="uniform",
    n_source=16,
    n_field=8,
)
