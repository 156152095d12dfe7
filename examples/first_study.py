"""A first study: BALD against random placement on the circle, in under a minute.

Run it from the repository root (from another folder it writes `results/` there):

    python examples/first_study.py

It takes under a minute on two CPU cores and needs no trained model and no compiled kernels:
both arms use the exact surrogate with the conjugate Gaussian reference posterior
(`posterior="gaussian"`), 5 robots, 8 trials of 4 iterations. It prints the mean W2 error
(lower is better) of each arm at every iteration and writes `results/first_study.nc`; then

    infotaxis-bench report results/first_study.nc --out results/first_study

writes a report (markdown, HTML and figures) beside it. To go further, swap a word: the
acquisition (`"variance"`), the posterior (`"smc"`, the exact posterior; slower, and its
kernels compile once on a new machine) or the scenario (`"hallway"`).
"""

from __future__ import annotations

from dataclasses import replace

from infotaxis_bench.studies import Arm, Study

bald = Arm("bald", surrogate="exact", posterior="gaussian", acquisition="bald")
study = Study(
    name="first_study",
    arms=[bald, replace(bald, label="random", acquisition="random")],
    scenario="circle",
    n_robots=5,
    n_iterations=4,
    n_trials=8,
    n_source=8,
    n_field=4,
    seed=0,
)

if __name__ == "__main__":  # worker processes re-import this file
    ds = study.run(executor="serial", out="results/first_study.nc", overwrite=True)
    print(ds.swap_dims(arm="label")["w2"].mean("trial").to_pandas().round(3))
