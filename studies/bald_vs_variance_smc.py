"""BALD vs variance vs random on the exact posterior (`exact@smc`), plus BALD with the joint
batch rule (BatchBALD: greedy joint information of the five readings).

The paper's claim, asked with a correct posterior: does variance need 5 iterations to match
one BALD iteration, and does BALD beat random placement? Same setting as
`bald_vs_variance.py` (circle, 5 robots, global waypoint, 8 iterations, seed 0, uniform
starts), with the SMC posterior and S = 16 exact draws per update (T = 1: each draw's field
is exact).

    infotaxis-bench run studies/bald_vs_variance_smc.py --executor processes --out bvv-smc.nc
"""

from __future__ import annotations

from infotaxis_bench.studies import Arm, Study

smc = dict(surrogate="exact", posterior="smc", controller="global_waypoint")

study = Study(
    name="bald_vs_variance_smc",
    scenario="circle",
    arms=[
        Arm("bald", acquisition="bald", **smc),
        Arm("variance", acquisition="variance", **smc),
        Arm("random", acquisition="random", **smc),
        Arm("bald-joint", acquisition="bald", controller_config={"batch": "joint"}, **smc),
    ],
    n_robots=5,
    n_iterations=8,
    n_trials=128,
    seed=0,
    init="uniform",
    n_source=16,
    n_field=1,
)
