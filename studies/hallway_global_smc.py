"""Global waypoint in the hallway from the ill-posed start, on the exact posterior
(`exact@smc`): BALD, variance and random placement.

The setting of `hallway_global.py` (5 robots start in a disk of radius 0.35 inside the
north-west room, 6 iterations, seed 2), with the SMC posterior over the 63 open-outlet flows,
the source count, centres and amplitudes, and S = 16 exact draws per update (T = 1).

    infotaxis-bench run studies/hallway_global_smc.py --executor processes --out hg-smc.nc
"""

from __future__ import annotations

from infotaxis_bench.studies import Arm, Study

smc = dict(surrogate="exact", posterior="smc", controller="global_waypoint")

study = Study(
    name="hallway_global_smc",
    scenario="hallway",
    arms=[
        Arm("bald", acquisition="bald", **smc),
        Arm("variance", acquisition="variance", **smc),
        Arm("random", acquisition="random", **smc),
    ],
    n_robots=5,
    n_iterations=6,
    n_trials=64,
    seed=2,
    init="cluster",
    init_config={"centre": (0.65, 3.35), "radius": 0.35},
    n_source=16,
    n_field=1,
)
