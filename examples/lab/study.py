"""The L-shaped laboratory (`lab.toml`) on the exact posterior: BALD, variance and random
placement with 3 robots, on `exact@smc` (the file's own prior and Stokes flows inferred by
sequential Monte Carlo: no training). Small enough for a few minutes on 2 cores:

    infotaxis-bench scenario check examples/lab/lab.toml --out results/lab.png
    infotaxis-bench run examples/lab/study.py --out results/lab.nc
    infotaxis-bench report results/lab.nc --out results/lab
"""

from dataclasses import replace
from pathlib import Path

from infotaxis_bench.studies import Arm, Study

LAB = Path(__file__).with_name("lab.toml")  # found wherever the command is run from
SMC = {"n_particles": 256}  # the sampler at a small size (docs/smc.md)

bald = Arm(
    "bald",
    surrogate="exact",
    posterior="smc",
    posterior_config=SMC,
    acquisition="bald",
    controller="global_waypoint",
)
arms = [bald, replace(bald, label="variance", acquisition="variance")]
arms.append(replace(bald, label="random", acquisition="random"))

study = Study(
    name="lab_smc",
    scenario=str(LAB),
    arms=arms,
    n_robots=3,
    n_iterations=5,
    n_trials=8,
    n_source=32,
    n_field=1,  # SMC draws are exact: one field per source draw
    seed=0,
)
