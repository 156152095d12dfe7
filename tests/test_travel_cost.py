"""The travel-aware acquisition wrapper `travel_cost`: its two rules, what it does in a study,
and the same results under every executor (it also runs through tests/test_conformance.py)."""

from __future__ import annotations

import numpy as np
import pytest

from infotaxis_bench.acquisitions import check_compatible, get_acquisition
from infotaxis_bench.errors import UserInputError
from infotaxis_bench.geometry.geodesic import geodesic
from infotaxis_bench.posteriors import PosteriorSamples
from infotaxis_bench.studies import Arm, Study

COMMON = {"surrogate": "exact", "posterior": "gaussian"}


@pytest.fixture(scope="module")
def draws(tiny_circle):
    rng = np.random.default_rng(3)
    n = tiny_circle.domain.n
    return PosteriorSamples(
        rng.normal(size=(6, n)),
        rng.normal(0, 0.3, (6, 1, n)) + rng.normal(0, 0.05, (6, 3, n)),
        0.02,
    )


def test_rules_against_their_definitions(tiny_circle, draws):
    dom = tiny_circle.domain
    x = np.array([[0.2, 0.1], [-0.5, -0.3]])
    d = geodesic(dom).field(x).min(axis=0)
    base = get_acquisition("variance").bind(dom)(draws, np.random.default_rng(0))
    per = get_acquisition("travel_cost", base="variance", offset=0.05).bind(dom).at(x)
    np.testing.assert_allclose(per(draws, np.random.default_rng(0)), base / (0.05 + d))
    pen = get_acquisition("travel_cost", base="variance", rule="penalty", lam=0.3).bind(dom)
    np.testing.assert_allclose(pen.at(x)(draws, np.random.default_rng(0)), base - 0.3 * d)
    # the penalised choice lies no farther than the base's
    assert d[np.argmax(pen.at(x)(draws, np.random.default_rng(0)))] <= d[np.argmax(base)]
    # without positions travel is free
    free = get_acquisition("travel_cost", base="variance", rule="penalty").bind(dom)
    np.testing.assert_array_equal(free(draws, np.random.default_rng(0)), base)


def test_forward_model_need_follows_the_base():
    class NoForward:
        name, has_forward_model = "baseline", False

    check_compatible(get_acquisition("travel_cost", base="variance"), NoForward())
    with pytest.raises(UserInputError, match="needs a forward model"):
        check_compatible(get_acquisition("travel_cost", base="bald"), NoForward())


@pytest.mark.parametrize(
    "options,needle",
    [
        ({"base": "bal"}, "unknown acquisition 'bal'"),
        ({"base": "travel_cost"}, "another registered acquisition"),
        ({"rule": "cheap"}, "unknown travel_cost rule"),
        ({"lam": -1.0}, "lam must be"),
        ({"offset": 0.0}, "offset must be"),
        ({"base": "variance", "base_config": {"statistic": "mad"}}, "statistic"),
    ],
)
def test_bad_options(options, needle):
    with pytest.raises(UserInputError, match=needle):
        get_acquisition("travel_cost", **options)


def _study(arms, trials=2):
    return Study(
        name="travel_cost",
        arms=arms,
        scenario="hallway",
        scenario_kwargs={"h": 0.35},
        n_robots=2,
        n_iterations=3,
        n_trials=trials,
        seed=8,
        n_source=6,
        n_field=2,
    )


def test_penalty_drives_less_than_its_base():
    arms = [
        Arm("bald", acquisition="bald", **COMMON),
        Arm(
            "bald_near",
            acquisition="travel_cost",
            acquisition_config={"base": "bald", "rule": "penalty", "lam": 5.0},
            **COMMON,
        ),
    ]
    ds = _study(arms, trials=3).run(executor="serial", progress=False)
    team = ds["travel"].sum(dim=("iteration", "robot"))  # (arm, trial)
    assert np.all(team.isel(arm=1).values < team.isel(arm=0).values)


def test_same_results_on_every_executor():
    import xarray as xr

    arms = [
        Arm(
            "per_distance",
            acquisition="travel_cost",
            acquisition_config={"base": "variance"},
            controller_config={"speed": 1.0},
            **COMMON,
        )
    ]
    study = _study(arms)

    def strip(ds):
        return ds.drop_vars("wall_time")

    serial = strip(study.run(executor="serial", progress=False))
    procs = strip(study.run(executor="processes", workers=2, progress=False))
    dask = strip(study.run(executor="dask", workers=2, progress=False))
    for other in (procs, dask):
        for name in serial.data_vars:
            np.testing.assert_array_equal(other[name].values, serial[name].values, err_msg=name)
    xr.testing.assert_equal(serial["travel"], dask["travel"])
