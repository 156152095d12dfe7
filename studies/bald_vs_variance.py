"""BALD vs variance vs random under the global waypoint policy (paper, "Active sensing via
mutual information", Fig. BALD_var_comp).

Circle, 5 robots sent each iteration to greedy maximisers of the utility (exclusion radius so
they do not pile up), 128 initial configurations, 8 iterations. The paper's finding: variance
needs 5 iterations to match one BALD iteration; compare `w2` of the "bald" arm at iteration 1
with the "variance" arm at iteration 5.

    infotaxis-bench run studies/bald_vs_variance.py --executor dask --out bald_vs_variance.nc

Surrogate: the exact-physics reference (no training). For the paper's CNWF-BALD change the one
word below to SURROGATE = "cnwf" (its posterior defaults to MC dropout; "transformer" has no
forward model, so only the variance and random arms apply to it).
"""

from __future__ import annotations

from infotaxis_bench.studies import Arm, Study

SURROGATE = "exact"  # or "cnwf"
# the Gaussian reference, as these results were recorded (reports/paper/); the exact posterior
# is the `_smc` twin of this file (or leave the posterior out: `smc` is the exact surrogate's
# default)
POSTERIOR = "gaussian" if SURROGATE == "exact" else None

study = Study(
    name="bald_vs_variance",
    scenario="circle",
    arms=Arm.product(
        acquisition=["bald", "variance", "random"],
        controller="global_waypoint",
        surrogate=SURROGATE,
        posterior=POSTERIOR,
    ),
    n_robots=5,
    n_iterations=8,
    n_trials=128,
    seed=0,
    init="uniform",
    n_source=16,
    n_field=8,
)
