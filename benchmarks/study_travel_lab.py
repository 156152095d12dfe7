"""Does the ranking hold once distance counts? exact@smc in the L-shaped lab (issue 43, point 5).

Backs the lab section of reports/paper/travel.md: `examples/lab/lab.toml` (8 x 6, an inner
corner and two pillars), 3 robots, global waypoints. Arms: BALD, BALD per unit distance
(`travel_cost` over BALD), variance, random and the nearest-first baseline (`nearest_first`:
each robot to the nearest unvisited node by geodesic distance; its acquisition is ignored),
each with free travel and with a travel budget of 2 per robot and iteration.

    infotaxis-bench run benchmarks/study_travel_lab.py --out results/travel_lab.nc
    infotaxis-bench report results/travel_lab.nc --out results/travel_lab
"""

from __future__ import annotations

from pathlib import Path

from infotaxis_bench.studies import Arm, Study

LAB = Path(__file__).resolve().parents[1] / "examples" / "lab" / "lab.toml"
SMC = {"n_particles": 256}  # the sampler at the example's size (docs/smc.md)
BUDGET = 2.0
RULES = {
    "bald": ("bald", {}, "global_waypoint"),
    "bald_per_distance": ("travel_cost", {"base": "bald"}, "global_waypoint"),
    "variance": ("variance", {}, "global_waypoint"),
    "random": ("random", {}, "global_waypoint"),
    "nearest": ("random", {}, "nearest_first"),
}

arms = [
    Arm(
        f"{label}-{travel}",
        surrogate="exact",
        posterior="smc",
        posterior_config=SMC,
        acquisition=acq,
        acquisition_config=acq_config,
        controller=controller,
        controller_config=ctl,
    )
    for travel, ctl in (("free", {}), ("budget", {"budget": BUDGET}))
    for label, (acq, acq_config, controller) in RULES.items()
]

study = Study(
    name="travel_lab",
    scenario=str(LAB),
    arms=arms,
    n_robots=3,
    n_iterations=5,
    n_trials=20,
    n_source=32,
    n_field=1,  # SMC draws are exact: one field per source draw
    seed=43,
)
