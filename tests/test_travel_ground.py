"""W2 with the geodesic ground cost (`Study(metric_config={"ground": "geodesic"})`).

Two sources on either side of a wall are farther apart along paths inside Omega than in a
straight line, so their geodesic W2 exceeds the Euclidean one; on a convex domain the two are
equal to round-off. The default (Euclidean, the paper's) leaves configs, hashes and results
as they were.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_travel import _run_cli
from test_travel_geodesic import WALL, around_wall, grid

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.geometry import geodesic as geo_mod
from infotaxis_bench.geometry.geodesic import Geodesic
from infotaxis_bench.metrics import cost_matrix, w2_squared
from infotaxis_bench.scenarios.sources import gaussian_sources
from infotaxis_bench.studies import Arm, Study


def _two_sources(dom, a, b, width=0.08):
    fa = gaussian_sources(dom, np.array([a]), np.array([1.0]), width)
    fb = gaussian_sources(dom, np.array([b]), np.array([1.0]), width)
    return fa, fb


def test_node_distances_exact_round_a_wall():
    dom = grid(40, 20, holes=[WALL])
    D = Geodesic(dom).node_distances()
    p = dom.points
    left = np.flatnonzero((p[:, 0] < 0.9) & (p[:, 1] < 0.4))[:40]
    right = np.flatnonzero((p[:, 0] > 1.1) & (p[:, 1] < 0.4))[:40]
    exact = np.array([[around_wall(p[i], p[j]) for j in right] for i in left])
    np.testing.assert_allclose(D[np.ix_(left, right)], exact, rtol=1e-12)
    np.testing.assert_allclose(D, D.T, rtol=0, atol=1e-12)
    E = np.linalg.norm(p[:, None] - p[None], axis=-1)
    assert np.all(D >= E - 1e-12)  # never shorter than the straight line


def test_geodesic_w2_larger_across_a_wall_equal_on_a_convex_domain(tiny_circle):
    dom = grid(40, 20, holes=[WALL])
    fa, fb = _two_sources(dom, (0.6, 0.2), (1.4, 0.2))
    euclid = w2_squared(fa, fb, dom.points, dom.weights, cost_matrix(dom.points))
    geo = w2_squared(fa, fb, dom.points, dom.weights, Geodesic(dom).node_distances() ** 2)
    # the mass goes round the wall's end (1.16 up, over and down), not 0.8 straight across
    assert np.sqrt(geo) > 1.4 * np.sqrt(euclid)
    assert np.sqrt(geo) == pytest.approx(around_wall(np.r_[0.6, 0.2], np.r_[1.4, 0.2]), rel=0.1)

    circle = tiny_circle.domain
    fa, fb = _two_sources(circle, (-0.4, 0.1), (0.5, -0.2), width=0.2)
    e = w2_squared(fa, fb, circle.points, circle.weights, cost_matrix(circle.points))
    g = w2_squared(fa, fb, circle.points, circle.weights, Geodesic(circle).node_distances() ** 2)
    assert g == pytest.approx(e, rel=1e-12, abs=1e-14)


def _study(metric_config=None, arms=None):
    extra = {} if metric_config is None else {"metric_config": metric_config}
    return Study(
        name="ground",
        arms=arms or [Arm("v", surrogate="exact", posterior="gaussian", acquisition="variance")],
        scenario="hallway",
        scenario_kwargs={"h": 0.35},
        n_robots=2,
        n_iterations=2,
        n_trials=2,
        seed=3,
        n_source=4,
        n_field=2,
        **extra,
    )


def test_default_config_and_hash_unchanged():
    plain, empty, explicit = _study(), _study({}), _study({"ground": "euclidean"})
    assert "metric_config" not in plain.to_config()
    assert plain.to_json() == empty.to_json() and plain.trial_hash() == empty.trial_hash()
    assert Study.from_config(explicit.to_json()).metric_config == {"ground": "euclidean"}
    assert explicit.trial_hash() != plain.trial_hash()


def test_geodesic_ground_in_a_hallway_study():
    plain = _study().run(executor="serial", progress=False)
    same = _study({"ground": "euclidean"}).run(executor="serial", progress=False)
    geo = _study({"ground": "geodesic"}).run(executor="serial", progress=False)
    np.testing.assert_array_equal(same["w2"].values, plain["w2"].values)
    # the loop is the same (the metric steers nothing): same positions, W2 scored otherwise
    np.testing.assert_array_equal(geo["position"].values, plain["position"].values)
    assert np.all(geo["w2"].values >= plain["w2"].values - 1e-9)
    assert np.any(geo["w2"].values > plain["w2"].values * 1.01)
    assert Study.from_config(geo.attrs["config"]).metric_config == {"ground": "geodesic"}
    assert "geodesic ground cost" in geo.attrs["error_metric"]  # the file says what W2 it holds
    assert plain.attrs["error_metric"] == "W2 (not squared), exact emd2"


@pytest.mark.parametrize(
    "metric_config,needle",
    [
        ({"ground": "manhattan"}, "metric_config['ground'] must be one of euclidean, geodesic"),
        ({"cost": "geodesic"}, "unknown metric_config key(s) cost"),
    ],
)
def test_bad_metric_config_refused(metric_config, needle):
    with pytest.raises(UserInputError, match=None) as exc:
        _study(metric_config).validate()
    assert needle in str(exc.value)


def test_too_many_nodes_refused(monkeypatch):
    monkeypatch.setattr(geo_mod, "MAX_NODE_DISTANCE_NODES", 100)
    with pytest.raises(UserInputError, match="the mesh has 304 nodes, at most 100") as exc:
        _study({"ground": "geodesic"}).validate()
    assert str(exc.value).startswith("metric_config ground='geodesic':")


def test_disconnected_mesh_refused():
    from infotaxis_bench.geometry import Domain, MeshData

    a = grid(4, 2)
    pts = np.vstack([a.points, a.points + [5.0, 0.0]])
    tri = np.vstack([a.triangles, a.triangles + a.n])
    e = np.sort(tri[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
    u, cnt = np.unique(e, axis=0, return_counts=True)
    dom = Domain(MeshData(pts, tri, {"wall": u[cnt == 1]}))
    with pytest.raises(UserInputError, match="disconnected parts"):
        Geodesic(dom).node_distances()


def test_cli_bad_ground_exit_2_nothing_written(capsys, tmp_path):
    rc, err, _ = _run_cli(
        capsys, tmp_path, study_options=", metric_config={'ground': 'wall-hugging'}"
    )
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2 and len(lines) == 1 and "metric_config['ground']" in lines[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study.py"]
