"""Distributed gossip with one exact posterior (`exact@smc`) per robot, against the
centralised planner, with and without faults.

The setting of `distributed.py` (circle, 5 robots, 10 iterations of information-gradient
ascent on BALD, r_c = 0.35 x diameter, seed 3), with the SMC posterior (S = 16 exact draws,
T = 1). Each gossip robot runs its own sampler on its own history. A third arm loses 30 % of
the messages and has robot 4 fail at the start of iteration 3 (its history is frozen; it
senses, sends and moves no more). Compare `w2_robot` of the gossip arms with `w2` of the
centralised arm, and read `knowledge` (robot, lag).

    infotaxis-bench run studies/distributed_smc.py --executor processes --out dist-smc.nc
"""

from __future__ import annotations

from infotaxis_bench.studies import Arm, Study

smc = dict(surrogate="exact", posterior="smc", acquisition="bald")

study = Study(
    name="distributed_smc",
    scenario="circle",
    arms=[
        Arm("centralised", controller="gradient_ascent", **smc),
        Arm("gossip", controller="gossip", controller_config={"policy": "gradient_ascent"}, **smc),
        Arm(
            "gossip-faulty",
            controller="gossip",
            controller_config={
                "policy": "gradient_ascent",
                "drop_prob": 0.3,
                "failed": (4,),
                "fail_at": 3,
            },
            **smc,
        ),
    ],
    n_robots=5,
    n_iterations=10,
    n_trials=32,
    seed=3,
    init="uniform",
    n_source=16,
    n_field=1,
)
