"""Information-gradient ascent on four-source instances, on the exact posterior (`exact@smc`).

The setting of `gradient_ascent.py` (circle, exactly four true sources, 5 robots placed
uniformly, a fixed step up the gradient of each robot's field per iteration, seed 1), with the
SMC posterior and S = 16 exact draws per update (T = 1: each draw's field is exact). The
paper's claim, asked with a correct posterior: an 86 % error reduction in three adaptive
iterations (15 sampling locations), and BALD better than the same walk without information
(`random`: the gradient of a random field).

    infotaxis-bench run studies/gradient_ascent_smc.py --executor processes --out ga-smc.nc
"""

from __future__ import annotations

from infotaxis_bench.studies import Arm, Study

smc = dict(surrogate="exact", posterior="smc", controller="gradient_ascent")

study = Study(
    name="gradient_ascent_smc",
    scenario="circle",
    arms=[Arm("bald", acquisition="bald", **smc), Arm("random", acquisition="random", **smc)],
    n_robots=5,
    n_iterations=3,
    n_trials=128,
    seed=1,
    init="uniform",
    n_sources=4,
    n_source=16,
    n_field=1,
)
