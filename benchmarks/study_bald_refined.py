"""Does refining the CNWF's source draws through its own forward model change what BALD achieves?

The paper study's circle setting (`studies/bald_vs_variance.py` with the shipped CNWF, 8 x 4
draws, seed 0): 5 robots, global waypoint, 128 initial configurations, 8 iterations. Two arms
on the same trials, both with the `refined` posterior (MC-dropout source draws moved to the MAP
of the readings' misfit through the CNWF, calibration "auto"): BALD and random placement. The
paper run's arms (runs/paper/bald_vs_variance-cnwf.nc: BALD, variance and random on plain MC
dropout) are paired with these on the same trials.

    infotaxis-bench run benchmarks/study_bald_refined.py --executor processes --workers 2 \\
        --out runs/studies/bald_refined.nc

With the environment variable `INFOTAXIS_VARIANCE_ARM=1` the file defines the third arm,
variance on the refined posterior, as a study of its own (`bald_refined_variance`; give it
another `--out`), so the two-arm results already stored stay valid:

    INFOTAXIS_VARIANCE_ARM=1 infotaxis-bench run benchmarks/study_bald_refined.py \\
        --executor processes --out runs/studies/variance_refined.nc

Backs the tables of `reports/benchmarks-history/2026-12-13.md`, "Physics-refined posterior", paragraph "BALD with the
refined posterior" (both commands are named there).
"""

from __future__ import annotations

import os

from infotaxis_bench.studies import Arm, Study

VARIANCE = os.environ.get("INFOTAXIS_VARIANCE_ARM") == "1"
arms = [
    Arm("bald_refined", surrogate="cnwf", posterior="refined", acquisition="bald"),
    Arm("random_refined", surrogate="cnwf", posterior="refined", acquisition="random"),
]
if VARIANCE:
    arms = [Arm("variance_refined", surrogate="cnwf", posterior="refined", acquisition="variance")]

study = Study(
    name="bald_refined_variance" if VARIANCE else "bald_refined",
    scenario="circle",
    arms=arms,
    n_robots=5,
    n_iterations=8,
    n_trials=128,
    seed=0,
    init="uniform",
    n_source=8,
    n_field=4,
)
