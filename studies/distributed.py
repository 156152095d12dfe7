"""Distributed CNWF-BALD (gossip, the paper's Algorithm 2) against the centralised planner
(paper, "Distributed Implementation", Figs. dist_demo and dist_comm).

Circle, 5 robots, 10 iterations. Both arms move by information-gradient ascent on BALD with
the same step; "centralised" shares every reading with every robot, "gossip" lets each robot
keep its own history and exchange it once per iteration with neighbours closer than r_c
(default 0.35 x diameter = 0.7: a robot hears from about half of the team). Compare
`w2_robot` of the gossip arm with `w2` of the centralised arm over iterations, and read
`knowledge` (robot, lag): the paper finds about 50 % of the latest readings (lag 0) and nearly
all of those 9 iterations old (lag 9) at every robot by the final iteration.

    infotaxis-bench run studies/distributed.py --executor dask --out distributed.nc

Surrogate: the exact-physics reference; for the paper's CNWF set SURROGATE = "cnwf".
"""

from __future__ import annotations

from infotaxis_bench.studies import Arm, Study

SURROGATE = "exact"  # or "cnwf"
# the Gaussian reference, as these results were recorded (reports/paper/); the exact posterior
# is the `_smc` twin of this file (or leave the posterior out: `smc` is the exact surrogate's
# default)
POSTERIOR = "gaussian" if SURROGATE == "exact" else None

study = Study(
    name="distributed",
    scenario="circle",
    arms=[
        Arm(
            "centralised",
            surrogate=SURROGATE,
            posterior=POSTERIOR,
            acquisition="bald",
            controller="gradient_ascent",
        ),
        Arm(
            "gossip",
            surrogate=SURROGATE,
            posterior=POSTERIOR,
            acquisition="bald",
            controller="gossip",
            controller_config={"policy": "gradient_ascent"},
        ),
    ],
    n_robots=5,
    n_iterations=10,
    n_trials=32,
    seed=3,
    init="uniform",
    n_source=16,
    n_field=8,
)
