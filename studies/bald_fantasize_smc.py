"""BALD with the fantasised batch rule on the exact posterior (`exact@smc`), on the trials of
`bald_vs_variance_smc.py`: the third way to choose five sites at once, next to the exclusion
radius (the "bald" arm there) and the joint information ("bald-joint").

`global_waypoint(batch="fantasize")` picks the sites one by one, each time conditioning the
draws on a fantasised reading at the sites already picked and re-running BALD. Same scenario,
seed, team, starts and draws as `bald_vs_variance_smc.py`, so trial i has the same instance
and starting positions and the arms pair trial by trial.

    infotaxis-bench run studies/bald_fantasize_smc.py --executor processes --out bf-smc.nc
"""

from __future__ import annotations

from infotaxis_bench.studies import Arm, Study

study = Study(
    name="bald_fantasize_smc",
    scenario="circle",
    arms=[
        Arm(
            "bald-fantasize",
            surrogate="exact",
            posterior="smc",
            acquisition="bald",
            controller="global_waypoint",
            controller_config={"batch": "fantasize"},
        )
    ],
    n_robots=5,
    n_iterations=8,
    n_trials=128,
    seed=0,
    init="uniform",
    n_source=16,
    n_field=1,
)
