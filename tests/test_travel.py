"""Robots that travel: speed, budget and readings along the path in the closed loop.

`speed=None` (the default) must reproduce results stored by the code before travel existed
(`fixtures/travel_jump.nc`, `fixtures/make_travel_fixture.py`) bit for bit; with travel
options every path a robot drives stays inside Omega, no leg is longer than the speed or the
budget allow, and bad options fail in one line with exit 2 and nothing written.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from test_travel_geodesic import grid, inside_everywhere

from infotaxis_bench import cli
from infotaxis_bench.controllers import get_controller
from infotaxis_bench.errors import UserInputError
from infotaxis_bench.geometry import Domain, MeshData
from infotaxis_bench.studies import Arm, Study
from infotaxis_bench.studies.trial import _check_travel

FIXTURES = Path(__file__).parent / "fixtures"
COMMON = {"surrogate": "exact", "posterior": "gaussian"}


def hallway(arms, robots=3, iterations=3, trials=1, seed=5, name="travel"):
    return Study(
        name=name,
        arms=arms,
        scenario="hallway",
        scenario_kwargs={"h": 0.35},
        n_robots=robots,
        n_iterations=iterations,
        n_trials=trials,
        seed=seed,
        n_source=6,
        n_field=2,
    )


def paths_of(ds, arm, trial, k, r):
    p = ds["path"].values[arm, trial, k, r]
    return p[~np.isnan(p[:, 0])]


def test_speed_none_reproduces_stored_results():
    stored = xr.load_dataset(FIXTURES / "travel_jump.nc")
    assert "travel" not in stored  # written before travel was recorded
    new = Study.from_config(stored.attrs["config"]).run(executor="serial", progress=False)
    np.testing.assert_array_equal(
        new["true_source"].values,
        stored["true_source"].values,
        err_msg="the fixture's instances differ: regenerate it with "
        "fixtures/make_travel_fixture.py from a checkout without travel",
    )
    for name in stored.data_vars:
        if name != "wall_time":
            np.testing.assert_array_equal(new[name].values, stored[name].values, err_msg=name)
    # the jumps are recorded as paths: each ends where its robot measured
    K = new.sizes["iteration"]
    for a in range(new.sizes["arm"]):
        for k in range(1, K):
            for r in range(new.sizes["robot"]):
                p = paths_of(new, a, 0, k, r)
                np.testing.assert_array_equal(p[-1], new["position"].values[a, 0, k, r])
                np.testing.assert_array_equal(p[0], new["position"].values[a, 0, k - 1, r])
    assert np.all(new["travel"].values[:, :, 0] == 0)
    assert np.all(new["travel"].values[:, :, 1:] >= 0)


@pytest.fixture(scope="module")
def travelled():
    """A tiny hallway study with travel: waypoints at a speed, with a budget, with both and
    readings along the way; gradient ascent and gossip at a speed."""
    arms = [
        Arm("speed", acquisition="bald", controller_config={"speed": 0.7}, **COMMON),
        Arm("budget", acquisition="variance", controller_config={"budget": 1.5}, **COMMON),
        Arm(
            "both",
            acquisition="bald",
            controller_config={"speed": 1.0, "budget": 2.0, "sample_every": 0.3},
            **COMMON,
        ),
        Arm(
            "gradient",
            acquisition="bald",
            controller="gradient_ascent",
            controller_config={"speed": 0.4},
            **COMMON,
        ),
        Arm(
            "gossip",
            acquisition="variance",
            controller="gossip",
            controller_config={"policy": "global_waypoint", "speed": 0.8},
            **COMMON,
        ),
    ]
    study = hallway(arms, robots=3, iterations=4, trials=2)
    return study, study.run(executor="serial", progress=False)


def test_every_path_stays_inside_the_domain(travelled):
    study, ds = travelled
    from infotaxis_bench.scenarios import get_scenario

    domain = get_scenario("hallway", h=0.35).domain
    A, N, K1, R = ds["travel"].shape
    crossed_walls = 0
    for a in range(A):
        for t in range(N):
            for k in range(1, K1):
                for r in range(R):
                    p = paths_of(ds, a, t, k, r)
                    assert inside_everywhere(domain, p, spacing=0.01), (a, t, k, r)
                    np.testing.assert_allclose(ds["travel"].values[a, t, k, r], _length(p))
                    np.testing.assert_array_equal(p[-1], ds["position"].values[a, t, k, r])
                    straight = np.linspace(p[0], p[-1], 400)
                    crossed_walls += not domain.contains(straight).all()
    assert crossed_walls > 0  # some trips went round a wall: the straight line would not do


def _length(p):
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def test_legs_within_speed_and_budget(travelled):
    _, ds = travelled
    tr = ds["travel"].swap_dims(arm="label")
    eps = 1e-9
    assert float(tr.sel(label="speed").max()) <= 0.7 + eps
    assert float(tr.sel(label="both").max()) <= 1.0 + eps
    assert float(tr.sel(label="gradient").max()) <= 0.4 + eps
    assert float(tr.sel(label="gossip").max()) <= 0.8 + eps
    # the budget ties a robot to sites it can reach: graph distances are upper bounds
    assert float(tr.sel(label="budget").max()) <= 1.5 + eps
    assert float(tr.sel(label="speed").isel(iteration=slice(1, None)).max()) > 0.6
    # some robots stop short of their site: positions off the mesh nodes
    from infotaxis_bench.scenarios import get_scenario

    pts = get_scenario("hallway", h=0.35).domain.points
    x = ds["position"].swap_dims(arm="label").sel(label="speed").values[:, 1:].reshape(-1, 2)
    off = np.min(np.linalg.norm(x[:, None] - pts[None], axis=-1), axis=1) > 1e-9
    assert off.any()


def test_readings_along_the_way_change_the_posterior(travelled):
    study, ds = travelled
    both = next(a for a in study.arms if a.label == "both")
    plain = Arm(
        "both", acquisition="bald", controller_config={"speed": 1.0, "budget": 2.0}, **COMMON
    )
    other = hallway([plain], robots=3, iterations=4, trials=2).run(
        executor="serial", progress=False
    )
    w_along = ds["w2"].swap_dims(arm="label").sel(label="both").values
    w_plain = other["w2"].isel(arm=0).values
    assert both.controller_config["sample_every"] == 0.3
    np.testing.assert_array_equal(w_along[:, 0], w_plain[:, 0])  # the same start
    assert not np.array_equal(w_along[:, 1:], w_plain[:, 1:])


def test_share_records_readings_along_the_way(tiny_circle):
    dom = tiny_circle.domain
    ctl = get_controller("global_waypoint", sample_every=0.1)
    rng = np.random.default_rng(0)
    state = ctl.init(np.array([[0.0, 0.0], [0.3, 0.1]]), dom, rng)
    along = (
        np.array([[0.1, 0.0], [0.2, 0.0], [0.3, 0.2]]),
        np.array([0.1, 0.2, 0.3]),
        np.array([0, 0, 1]),
    )
    state = ctl.share(state, np.zeros(2), 0.02, rng, along=along)
    assert len(state.log_d) == 5 and state.log_id[:, 1].tolist() == [0, 1, 0, 0, 1]
    with pytest.raises(UserInputError, match="readings along the way"):
        ctl.share(
            state, np.zeros(2), 0.02, rng, along=(np.zeros((1, 2)), np.zeros(1), np.array([5]))
        )


def test_speed_assigns_sites_by_geodesic_travel():
    """Two robots, two sites: the straight-line assignment sends each robot through the
    wall; by travel inside the room each takes the site on its own side."""
    dom = grid(40, 20, holes=[((0.95, 1.05), (0.0, 0.9))])
    x = np.array([[0.9, 0.1], [1.1, 0.95]])
    sites = [
        int(np.argmin(np.linalg.norm(dom.points - p, axis=1))) for p in ([1.2, 0.1], [0.8, 0.7])
    ]
    U = np.zeros(dom.n)
    U[sites] = [2.0, 1.0]
    rng = np.random.default_rng(0)
    for speed, expect in ((None, [0, 1]), (10.0, [1, 0])):
        ctl = get_controller("global_waypoint", exclusion_radius=0.0, speed=speed)
        state = ctl.share(ctl.init(x, dom, rng), np.zeros(2), 0.02, rng)
        got = ctl.sites(state, U, dom)
        assert got.tolist() == [sites[e] for e in expect], speed


# ---- bad input ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "option,value",
    [("speed", 0), ("speed", -1.0), ("budget", 0.0), ("budget", -2), ("sample_every", -0.1)],
)
def test_bad_travel_options_refused(option, value):
    with pytest.raises(UserInputError, match=f"{option} must be a positive finite length"):
        get_controller("global_waypoint", **{option: value})
    with pytest.raises(UserInputError, match=option):
        get_controller("gradient_ascent", **{option: value})


def test_dt_and_speed_together_refused():
    with pytest.raises(UserInputError, match="dt or as speed, not both"):
        get_controller("gradient_ascent", dt=0.2, speed=0.3)


def test_disconnected_mesh_refused_for_travel():
    a = grid(4, 2, lx=1.0, jitter=0.0)
    pts = np.vstack([a.points, a.points + [2.0, 0.0]])
    tri = np.vstack([a.triangles, a.triangles + a.n])
    edges = np.vstack([a.boundary_edges, a.boundary_edges + a.n])
    dom = Domain(MeshData(pts, tri, {"wall": edges}))
    arm = Arm("far", controller_config={"speed": 1.0})
    ctl = get_controller("global_waypoint", speed=1.0)
    with pytest.raises(UserInputError, match="arm 'far': the mesh has 2 disconnected parts"):
        _check_travel(arm, ctl, None, dom)
    _check_travel(arm, get_controller("global_waypoint"), None, dom)  # jumps: as before


def _run_cli(
    capsys, tmp_path, config: str = "{}", study_options: str = ""
) -> tuple[int, str, Path]:
    """`run` a one-trial hallway study file with the arm's `controller_config` and extra
    `Study` keyword arguments (source text); returns the exit code, stderr and the out path."""
    study = tmp_path / "study.py"
    study.write_text(
        "from infotaxis_bench.studies import Arm, Study\n"
        f"arm = Arm('a', surrogate='exact', posterior='gaussian', controller_config={config})\n"
        "study = Study(name='t', arms=[arm], scenario='hallway', scenario_kwargs={'h': 0.35},\n"
        f"              n_robots=2, n_iterations=1, n_trials=1, n_source=4, n_field=2{study_options})\n"
    )
    out = tmp_path / "out.nc"
    try:
        rc = cli.main(["run", str(study), "--out", str(out)])
    except SystemExit as exc:
        rc = exc.code
    _, err = capsys.readouterr()
    return rc, err, out


@pytest.mark.parametrize(
    "config,needle",
    [
        ("{'speed': -1.0}", "speed must be a positive finite length"),
        ("{'speed': 0}", "speed must be a positive finite length"),
        ("{'budget': 0.0}", "budget must be a positive finite length"),
        ("{'budget': 0.001}", "too small to reach any node"),
    ],
)
def test_cli_bad_travel_exit_2_nothing_written(capsys, tmp_path, config, needle):
    rc, err, out = _run_cli(capsys, tmp_path, config)
    assert rc == 2
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in err, err
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study.py"]


# ---- reports --------------------------------------------------------------------------------
def test_distance_to_localise_counts_censored_trials():
    from infotaxis_bench.reports.active import _median_censored, distance_to_localise

    w2 = np.array([[[1.0, 0.5, 0.2], [1.0, 0.9, 0.8], [1.0, 0.4, 0.1]]])  # (arm, trial, it)
    travel = np.array([[0.0, 1.0], [2.0, 1.0], [1.0, 3.0]])  # (iteration, robot), every trial
    ds = xr.Dataset(
        {
            "w2": (("arm", "trial", "iteration"), w2),
            "travel": (
                ("arm", "trial", "iteration", "robot"),
                np.broadcast_to(travel, (1, 3, 3, 2)),
            ),
        }
    )
    d, reached = distance_to_localise(ds, 0, 0.45)
    # trial 0 reaches 0.45 at iteration 2 (team distance 1 + 3 + 4), trial 1 never, trial 2 at 1
    np.testing.assert_array_equal(d, [8.0, np.inf, 4.0])
    assert reached == 2
    assert _median_censored(d) == 8.0
    assert not np.isfinite(_median_censored(np.array([1.0, np.inf, np.inf])))


def test_report_shows_distance(travelled, tmp_path):
    from infotaxis_bench.reports.active import arm_table
    from infotaxis_bench.reports.base import Entry
    from infotaxis_bench.reports.figures_active import driven_paths, error_curves, trial_map

    _, ds = travelled
    entry = Entry("travel", ds)
    table = arm_table([entry])
    assert "team distance / trial" in table.columns
    col = table.columns.index("distance to localise (reached)")
    assert all(row[col].endswith("/2)") for row in table.rows)
    fig = error_curves([entry])
    axes = fig.get_axes()
    assert any("team distance" in ax.get_xlabel() for ax in axes)
    routes = driven_paths(ds, 0, 0)
    assert len(routes) == ds.sizes["robot"] and all(len(r) >= ds.sizes["iteration"] for r in routes)
    trial_map(entry, 0).savefig(tmp_path / "map.png")
    # a file written before travel: no distance columns, no distance panel
    old = arm_table([Entry("old", xr.load_dataset(FIXTURES / "travel_jump.nc"))])
    assert "team distance / trial" not in old.columns
