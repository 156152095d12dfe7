"""Global waypoint BALD in the hallway with rooms from an ill-posed start (paper, "Deployment
in complex geometries", Fig. hall_bald).

All 5 robots start inside the north-west room (x in [0, 1.3], y in [2.7, 4]; a disk of radius
0.35 about its centre), which the flow reaches only through a doorway, so the first readings
say little about sources elsewhere. The global waypoint policy then sends the robots to the
BALD maximisers anywhere in the hallway; variance under the same policy is the baseline.

    infotaxis-bench run studies/hallway_global.py --executor dask --out hallway_global.nc

Surrogate: the exact-physics reference (a mixture over the 63 open-outlet flows); for the
paper's CNWF set SURROGATE = "cnwf".
"""

from __future__ import annotations

from infotaxis_bench.studies import Arm, Study

SURROGATE = "exact"  # or "cnwf"
# the Gaussian reference, as these results were recorded (reports/paper/); the exact posterior
# is the `_smc` twin of this file (or leave the posterior out: `smc` is the exact surrogate's
# default)
POSTERIOR = "gaussian" if SURROGATE == "exact" else None

NW_ROOM_CENTRE = (0.65, 3.35)

study = Study(
    name="hallway_global",
    scenario="hallway",
    arms=Arm.product(
        acquisition=["bald", "variance"],
        controller="global_waypoint",
        surrogate=SURROGATE,
        posterior=POSTERIOR,
    ),
    n_robots=5,
    n_iterations=6,
    n_trials=32,
    seed=2,
    init="cluster",
    init_config={"centre": NW_ROOM_CENTRE, "radius": 0.35},
    n_source=16,
    n_field=8,
)
