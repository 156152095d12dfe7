"""The nearest-first baseline (`controller="nearest_first"`): each robot to the nearest node
no reading covers yet, by geodesic distance; the same result on every executor."""

from __future__ import annotations

import numpy as np
import pytest
import xarray as xr
from test_travel_geodesic import WALL, grid

from infotaxis_bench.controllers import get_controller
from infotaxis_bench.errors import UserInputError
from infotaxis_bench.geometry.geodesic import geodesic
from infotaxis_bench.studies import Arm, Study

SIGMA = 0.02


def _step(ctrl, domain, x):
    rng = np.random.default_rng(0)
    state = ctrl.init(x, domain, rng)
    state = ctrl.share(state, np.zeros(len(x)), SIGMA, rng)
    return state, ctrl.move(state, np.zeros(domain.n), domain, rng)


def test_the_nearest_unvisited_node_is_on_this_side_of_the_wall():
    dom = grid(40, 20, holes=[WALL])
    x = np.array([[0.9, 0.3]])  # just left of the wall (x = 0.95..1.05, y < 0.6)
    ctrl = get_controller("nearest_first", visit_radius=0.3)
    _, after = _step(ctrl, dom, x)
    site = after.positions[0]
    d = geodesic(dom).field(x)[0]
    j = int(np.flatnonzero(np.all(dom.points == site, axis=1))[0])
    assert site[0] < 0.95  # the straight-line nearest unvisited nodes lie across the wall
    unvisited = d > 0.3
    assert d[j] == d[unvisited].min()  # the nearest of the unvisited, by geodesic distance
    straight = np.linalg.norm(dom.points - x, axis=1)
    assert dom.points[np.argmin(np.where(unvisited, straight, np.inf)), 0] > 1.0


def test_the_team_covers_new_ground_every_iteration(tiny_circle):
    dom = tiny_circle.domain
    ctrl = get_controller("nearest_first")
    radius = ctrl.config.radius(dom)
    rng = np.random.default_rng(1)
    inner = np.flatnonzero(~dom.boundary)
    state = ctrl.init(dom.points[inner[[0, 7]]], dom, rng)
    for _ in range(4):
        state = ctrl.share(state, rng.normal(size=2), SIGMA, rng)
        before = state.log_x.copy()
        state = ctrl.move(state, rng.random(dom.n), dom, rng)
        near = geodesic(dom).field(before).min(0)
        for p in state.positions:  # each new site is one no reading covered
            j = int(np.flatnonzero(np.all(dom.points == p, axis=1))[0])
            assert near[j] > radius
        gap = geodesic(dom).field(state.positions[:1])[0]
        j1 = int(np.flatnonzero(np.all(dom.points == state.positions[1], axis=1))[0])
        assert gap[j1] > radius  # the two robots head for different spots


def test_utilities_are_ignored_but_checked(tiny_circle):
    dom = tiny_circle.domain
    ctrl = get_controller("nearest_first")
    rng = np.random.default_rng(0)
    state = ctrl.share(ctrl.init(dom.points[[5, 40]], dom, rng), np.zeros(2), SIGMA, rng)
    a = ctrl.move(state, np.zeros(dom.n), dom, rng).positions
    b = ctrl.move(state, rng.random((2, dom.n)), dom, rng).positions
    np.testing.assert_array_equal(a, b)
    with pytest.raises(UserInputError, match="utilities must have shape"):
        ctrl.move(state, np.zeros(dom.n - 1), dom, rng)


@pytest.mark.parametrize("value", [-0.1, float("nan"), "far"])
def test_bad_visit_radius_refused(value):
    with pytest.raises(UserInputError, match="visit_radius"):
        get_controller("nearest_first", visit_radius=value)


def test_every_executor_gives_the_serial_result():
    study = Study(
        name="nearest",
        arms=[
            Arm(
                "nearest",
                surrogate="exact",
                posterior="gaussian",
                acquisition="random",
                controller="nearest_first",
            ),
            Arm(
                "nearest-budget",
                surrogate="exact",
                posterior="gaussian",
                acquisition="random",
                controller="nearest_first",
                controller_config={"budget": 1.0, "speed": 0.8},
            ),
        ],
        scenario="hallway",
        scenario_kwargs={"h": 0.35},
        n_robots=2,
        n_iterations=3,
        n_trials=2,
        n_source=4,
        n_field=2,
        seed=7,
    )
    serial = study.run(progress=False).drop_vars("wall_time")
    assert np.all(np.isfinite(serial["w2"]))
    assert np.nanmax(serial["travel"].values[1]) <= 0.8 + 1e-9
    for executor in ("processes", "dask"):
        ds = study.run(executor=executor, workers=1, progress=False)
        xr.testing.assert_identical(ds.drop_vars("wall_time"), serial)
