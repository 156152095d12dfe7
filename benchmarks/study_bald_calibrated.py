"""Does calibrating the CNWF's MC-dropout predictive change what BALD achieves?

The paper study's circle setting (`studies/bald_vs_variance.py` with the shipped CNWF, 8 x 4
draws): 5 robots, global waypoint, 128 initial configurations, 8 iterations. Two arms on the same
trials: BALD on the raw MC-dropout posterior (the paper's CNWF-BALD) and BALD on the calibrated
one (`calibration="auto"`: the per-m field-spread inflation and model-discrepancy noise fitted
on validation data, shipped next to the checkpoint). Variance and random are unchanged by the
calibration (a uniform inflation does not reorder the variance; random ignores the posterior).

    infotaxis-bench run benchmarks/study_bald_calibrated.py --executor processes --out runs/studies/bald_cal.nc

Backs the table of `reports/benchmarks-history/2026-12-13.md`, "BALD on the calibrated CNWF predictive" (its command
is named there).
"""

from __future__ import annotations

from infotaxis_bench.studies import Arm, Study

study = Study(
    name="bald_calibrated",
    scenario="circle",
    arms=[
        Arm("bald", surrogate="cnwf", acquisition="bald"),
        Arm(
            "bald_calibrated",
            surrogate="cnwf",
            acquisition="bald",
            posterior_config={"calibration": "auto"},
        ),
    ],
    n_robots=5,
    n_iterations=8,
    n_trials=128,
    seed=0,
    init="uniform",
    n_source=8,
    n_field=4,
)
