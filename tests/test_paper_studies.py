"""Each paper study in `studies/` runs end to end in a tiny configuration.

The files are loaded as a user's `infotaxis-bench run` would load them, then shrunk: 1-2
trials, 1-2 iterations, a coarse mesh, S = 4 source and T = 2 field draws.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from infotaxis_bench.scenarios import SCENARIOS
from infotaxis_bench.studies import load_study

STUDIES = Path(__file__).resolve().parents[1] / "studies"
TINY_H = {"circle": 0.2, "hallway": 0.35}


def shrink(study, trials: int = 1, iterations: int = 1):
    return study.replace(
        n_trials=trials,
        n_iterations=iterations,
        n_source=4,
        n_field=2,
        scenario_kwargs={"h": TINY_H[study.scenario]},
    )


def run_file(name: str, **kw):
    study = load_study(STUDIES / f"{name}.py")
    assert study.name == name
    assert all(a.surrogate == "exact" for a in study.arms)  # runs without trained models
    # a paper study whose scenario is missing is a failure, not a skip
    assert study.scenario in SCENARIOS, f"{name} names an unregistered scenario {study.scenario!r}"
    return study, shrink(study, **kw).run(progress=False)


def test_bald_vs_variance():
    study, ds = run_file("bald_vs_variance")
    assert (study.n_trials, study.n_iterations, study.n_robots) == (128, 8, 5)
    assert list(ds["acquisition"].values) == ["bald", "variance", "random"]
    assert set(ds["controller"].values) == {"global_waypoint"}
    assert np.all(np.isfinite(ds["w2"]))


def test_gradient_ascent():
    study, ds = run_file("gradient_ascent", iterations=2)
    assert study.n_sources == 4
    assert np.all(np.isfinite(ds["source_xy"].isel(source=slice(0, 4))))
    assert ds["source_xy"].isel(source=4).isnull().all()
    assert np.all(np.isfinite(ds["w2"]))


def test_hallway_global():
    study, ds = run_file("hallway_global")
    centre = np.asarray(study.init_config["centre"])
    start = ds["position"].isel(iteration=0).values  # (arm, trial, robot, xy)
    assert np.all(np.linalg.norm(start - centre, axis=-1) <= study.init_config["radius"])
    assert np.all(np.isfinite(ds["w2"]))


def test_distributed():
    study, ds = run_file("distributed", iterations=2)
    by_label = ds.swap_dims(arm="label")
    gossip, central = by_label.sel(label="gossip"), by_label.sel(label="centralised")
    assert np.all(np.isfinite(gossip["w2_robot"])) and central["w2_robot"].isnull().all()
    k = gossip["knowledge"]
    assert np.all((k >= 0) & (k <= 1))
    assert np.all(k.isel(lag=-1) >= k.isel(lag=0) - 1e-12)  # older readings spread further


def test_bald_vs_variance_on_smc():
    study = load_study(STUDIES / "bald_vs_variance_smc.py")
    assert study.name == "bald_vs_variance_smc"
    assert (study.n_trials, study.n_iterations, study.n_robots) == (128, 8, 5)
    assert {a.posterior for a in study.arms} == {"smc"}
    small = shrink(study).replace(
        n_field=1,
        arms=[replace(a, posterior_config={"n_particles": 32, "n_moves": 1}) for a in study.arms],
    )
    ds = small.run(progress=False)
    assert list(ds["label"].values) == ["bald", "variance", "random", "bald-joint"]
    assert np.all(np.isfinite(ds["w2"]))


def test_the_limit_gap_studies_pair_trial_by_trial():
    """`benchmarks/limit_gap.py` pairs trial i of `bald_vs_variance_smc`, `cnwf_bald` and
    `cnwf_smc_bald`: the three must share the scenario, seed, team, start rule, iteration count
    and trial count (so trial i draws the same instance and starts), and carry the arms the
    script reads, on the posteriors their names say."""
    smc, paper, learned = (
        load_study(STUDIES / f"{n}.py")
        for n in ("bald_vs_variance_smc", "cnwf_bald", "cnwf_smc_bald")
    )
    keys = ("scenario", "seed", "n_robots", "n_iterations", "n_trials", "init", "n_source")
    for other in (paper, learned):
        assert {k: getattr(other, k) for k in keys} == {k: getattr(smc, k) for k in keys}
    assert [a.label for a in paper.arms] == ["cnwf-bald"]
    assert paper.arms[0].surrogate == "cnwf" and paper.arms[0].acquisition == "bald"
    assert [a.label for a in learned.arms] == ["bald", "variance", "random"]
    assert {(a.surrogate, a.posterior) for a in learned.arms} == {("cnwf", "smc")}
    assert [a.acquisition for a in learned.arms] == ["bald", "variance", "random"]
    assert {a.controller for a in smc.arms + paper.arms + learned.arms} == {"global_waypoint"}
