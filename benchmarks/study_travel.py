"""Does the paper's ranking hold once distance counts? exact@smc on the hallway.

Backs reports/paper/travel.md (issue 43, point 5, small size). Arms: BALD, BALD per unit
distance (`travel_cost`), variance and random, each with free travel (robots reach their
sites within an iteration; the distance they drove is recorded) and with a travel budget of
1.5 per robot and iteration (6 x 4 hallway).

    infotaxis-bench run benchmarks/study_travel.py --out results/travel.nc
    infotaxis-bench report results/travel.nc --out reports/paper/travel
"""

from __future__ import annotations

from infotaxis_bench.studies import Arm, Study

BUDGET = 1.5
ACQUISITIONS = {
    "bald": ("bald", {}),
    "bald_per_distance": ("travel_cost", {"base": "bald"}),
    "variance": ("variance", {}),
    "random": ("random", {}),
}

arms = []
for travel, ctl in (("free", {}), ("budget", {"budget": BUDGET})):
    for label, (acq, acq_config) in ACQUISITIONS.items():
        arms.append(
            Arm(
                f"{label}-{travel}",
                surrogate="exact",
                posterior="smc",
                acquisition=acq,
                acquisition_config=acq_config,
                controller="global_waypoint",
                controller_config=ctl,
            )
        )

study = Study(
    name="travel",
    arms=arms,
    scenario="hallway",
    n_robots=3,
    n_iterations=6,
    n_trials=6,
    seed=43,
)
