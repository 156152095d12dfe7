"""Does refining the CNWF's source draws through its own forward model change what BALD achieves?

The paper study's circle setting (`studies/bald_vs_variance.py` with the shipped CNWF, 8 x 4
draws, seed 0): 5 robots, global waypoint, 128 initial configurations, 8 iterations. Two arms
on the same trials, both with the `refined` posterior (MC-dropout source draws moved to the MAP
of the readings' misfit through the CNWF, calibration "auto"): BALD and random placement. The
paper run's arms (runs/paper/bald_vs_variance-cnwf.nc: BALD, variance and random on plain MC
dropout) are paired with these on the same trials.

    infotaxis-bench run benchmarks/study_bald_refined.py --executor processes --workers 2 \\
        --out runs/studies/bald_refined.nc
"""

from __future__ import annotations

from infotaxis_bench.studies import Arm, Study

study = Study(
    name="bald_refined",
    scenario="circle",
    arms=[
        Arm("bald_refined", surrogate="cnwf", posterior="refined", acquisition="bald"),
        Arm("random_refined", surrogate="cnwf", posterior="refined", acquisition="random"),
    ],
    n_robots=5,
    n_iterations=8,
    n_trials=128,
    seed=0,
    init="uniform",
    n_source=8,
    n_field=4,
)
