"""Walls block radio: gossip on the hallway with and without line of sight (issue 43).

Backs the "Gossip through walls" section of reports/paper/travel.md: exact@smc, 4 robots,
BALD, gossip with its default radius (0.35 x the hallway's 6 units, 2.1), once by distance
alone (the paper's rule, radio through walls) and once with `line_of_sight=True` (a link also
needs the straight segment between the two robots inside the hallway).

    infotaxis-bench run benchmarks/study_travel_sight.py --out results/travel_sight.nc
"""

from __future__ import annotations

from infotaxis_bench.studies import Arm, Study

arms = [
    Arm(
        f"gossip-{label}",
        surrogate="exact",
        posterior="smc",
        acquisition="bald",
        controller="gossip",
        controller_config={"line_of_sight": sight},
    )
    for label, sight in (("radius", False), ("sight", True))
]

study = Study(
    name="travel_sight",
    arms=arms,
    scenario="hallway",
    n_robots=4,
    n_iterations=6,
    n_trials=8,
    seed=43,
)
