"""Thompson sampling and the expected W2-error reduction (the plug-in files of the top-level
`acquisitions/` folder) against BALD and random placement on the exact posterior
(`exact@smc`): the study behind reports/acquisitions.md.

The demo's setting made small, so it runs in minutes on one core: the circle, 5 robots under
`global_waypoint` (greedy with the default exclusion radius), uniform starts, 4 iterations,
6 trials, seed 0, S = 16 exact SMC draws per update (T = 1). The plug-ins are loaded by path
(`load_plugin_file`); every executor gets their text.

    infotaxis-bench run benchmarks/acquisitions_vs_bald.py --out results/acquisitions.nc
    infotaxis-bench report results/acquisitions.nc --out results/acquisitions-report
"""

from __future__ import annotations

from pathlib import Path

from infotaxis_bench.plugins import load_plugin_file
from infotaxis_bench.studies import Arm, Study

PLUGINS = Path(__file__).resolve().parents[1] / "acquisitions"
for name in ("thompson.py", "w2_reduction.py"):
    load_plugin_file(PLUGINS / name)

smc = dict(surrogate="exact", posterior="smc", controller="global_waypoint")

study = Study(
    name="acquisitions_vs_bald",
    scenario="circle",
    arms=[
        Arm("bald", acquisition="bald", **smc),
        Arm("w2_reduction", acquisition="w2_reduction", **smc),
        Arm("thompson", acquisition="thompson", **smc),
        Arm("random", acquisition="random", **smc),
    ],
    n_robots=5,
    n_iterations=4,
    n_trials=6,
    seed=0,
    init="uniform",
    n_source=16,
    n_field=1,
)
