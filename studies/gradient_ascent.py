"""Local information-gradient ascent on four-source instances (paper, "Local Exploration via
Information Gradient Ascent", Fig. gradient_ascent_demo), over many trials instead of one demo.

Circle, exactly four true sources, 5 robots uniformly placed, each moving a fixed step up the
gradient of its BALD field every iteration (`gradient_ascent`, x <- x + dt grad U / |grad U|).
The paper reports an 86 % error reduction in three adaptive iterations with 15 sampling
locations in all. Iteration 0 is the initial measurement, so the dataset holds both readings:
`1 - w2[iteration=2] / w2[iteration=0]` after 15 locations (three sensing rounds, the paper's
count) and `1 - w2[iteration=3] / w2[iteration=0]` after three adaptive moves.

    infotaxis-bench run studies/gradient_ascent.py --executor dask --out gradient_ascent.nc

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
    name="gradient_ascent",
    scenario="circle",
    arms=Arm.product(
        acquisition=["bald", "random"],  # random: the same walk without information
        controller="gradient_ascent",
        surrogate=SURROGATE,
        posterior=POSTERIOR,
    ),
    n_robots=5,
    n_iterations=3,
    n_trials=128,
    seed=1,
    init="uniform",
    n_sources=4,
    n_source=16,
    n_field=8,
)
