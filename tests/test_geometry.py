"""Meshes and the discrete domain: location, interpolation, gradients, projection, caches."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import TINY_H

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.geometry import (
    HALLWAY_INLETS,
    HALLWAY_OUTLETS,
    HALLWAY_POLYGON,
    Domain,
    load_mesh,
)


@pytest.fixture(scope="module", params=["circle", "hallway"])
def domain(request) -> Domain:
    return Domain.build(request.param, TINY_H[request.param])


def _inside_points(domain: Domain, k: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    lo, hi = domain.points.min(0), domain.points.max(0)
    x = lo + (hi - lo) * rng.random((8 * k, 2))
    return x[domain.contains(x)][:k]


def _linear(x: np.ndarray) -> np.ndarray:
    return 0.7 - 1.3 * x[..., 0] + 2.1 * x[..., 1]


LINEAR_GRAD = np.array([-1.3, 2.1])


def test_locate_finds_the_containing_cell(domain):
    cells, bary = domain.locate(domain.centroids)
    np.testing.assert_array_equal(cells, np.arange(len(domain.triangles)))
    np.testing.assert_allclose(bary, 1 / 3, atol=1e-12)
    x = _inside_points(domain, 200)
    cells, bary = domain.locate(x)
    assert np.all(cells >= 0)
    np.testing.assert_allclose(bary.sum(1), 1.0)
    recon = np.einsum("kv,kvd->kd", bary, domain.points[domain.triangles[cells]])
    np.testing.assert_allclose(recon, x, atol=1e-12)


def test_vertices_are_located(domain):
    cells, _ = domain.locate(domain.points)
    assert np.all(cells >= 0)
    values = np.arange(domain.n, dtype=float)
    np.testing.assert_allclose(domain.interpolate(values, domain.points), values, atol=1e-9)


def test_interpolation_and_gradient_of_linear_field_are_exact(domain):
    u = _linear(domain.points)
    x = _inside_points(domain, 300, seed=1)
    np.testing.assert_allclose(domain.interpolate(u, x), _linear(x), atol=1e-12)
    np.testing.assert_allclose(
        domain.gradient(u, x), np.broadcast_to(LINEAR_GRAD, x.shape), atol=1e-11
    )
    H = domain.interpolation_matrix(x)
    assert H.shape == (len(x), domain.n)
    np.testing.assert_allclose(H @ u, _linear(x), atol=1e-12)
    # batched fields (..., n) -> (..., k)
    U = np.stack([u, 2 * u])
    np.testing.assert_allclose(domain.interpolate(U, x)[1], 2 * _linear(x), atol=1e-12)


def test_nodal_gradient_exact_for_linear_fields(domain):
    u = _linear(domain.points)
    g = domain.nodal_gradient(u)
    interior = ~domain.boundary
    assert g.shape == (domain.n, 2)
    np.testing.assert_allclose(
        g[interior], np.broadcast_to(LINEAR_GRAD, g[interior].shape), atol=1e-11
    )
    np.testing.assert_allclose(domain.nodal_gradient(np.stack([u, u]))[0], g)


def test_outside_points_give_a_clear_error(domain):
    far = domain.points.max(0) + 1.0
    assert not domain.contains(far[None])[0]
    with pytest.raises(UserInputError, match="outside the domain.*project_inside"):
        domain.interpolate(np.zeros(domain.n), far[None])
    with pytest.raises(UserInputError, match="outside"):
        domain.gradient(np.zeros(domain.n), far[None])
    with pytest.raises(UserInputError, match=r"shape \(k, 2\)"):
        domain.locate(np.zeros((4, 3)))


OUTSIDE = {
    "circle": np.array([[1.3, 0.0], [0.0, -2.0], [-0.9, 0.9], [3.0, 3.0]]),
    # inside the solid blocks between the corridors, and beyond the east end
    "hallway": np.array([[1.0, 1.0], [3.0, 0.5], [3.0, 3.5], [6.5, 2.0], [4.6, 0.5]]),
}


def test_project_inside(domain):
    kind = domain.mesh.params["kind"]
    out = OUTSIDE[kind]
    assert not domain.contains(out).any()
    proj = domain.project_inside(out)
    assert domain.contains(proj).all()
    # moved to (just inside) the nearest boundary point
    moved = np.linalg.norm(proj - out, axis=1)
    np.testing.assert_allclose(moved, domain.distance_to_boundary(out), atol=0.02)
    inside = _inside_points(domain, 50, seed=2)
    np.testing.assert_array_equal(domain.project_inside(inside), inside)
    mixed = np.vstack([inside[:3], out[:2]])
    np.testing.assert_array_equal(domain.project_inside(mixed)[:3], inside[:3])


def _segment_distance(x, poly) -> np.ndarray:
    """Distance from points `x (k, 2)` to the closed polygon `poly` (its straight sides)."""
    a = np.asarray(poly, float)
    b = np.roll(a, -1, axis=0)
    t = np.clip(np.einsum("ksd,sd->ks", x[:, None] - a, b - a) / np.sum((b - a) ** 2, 1), 0, 1)
    return np.linalg.norm(x[:, None] - (a + t[..., None] * (b - a)), axis=-1).min(1)


def test_distance_to_boundary_against_the_geometry(domain):
    """The wall distance (source margins, projection) against the geometry itself: zero at the
    midpoints of the boundary edges; for the hallway the distance to its polygon's sides
    (which the mesh boundary subdivides exactly); for the disk 1 - |x| less at most the
    sagitta of a boundary edge inside, |x| - 1 or a little more outside."""
    mids = domain.points[domain.boundary_edges].mean(1)
    np.testing.assert_allclose(domain.distance_to_boundary(mids), 0.0, atol=1e-12)
    x = _inside_points(domain, 300, seed=3)
    out = OUTSIDE[domain.mesh.params["kind"]]
    d, d_out = domain.distance_to_boundary(x), domain.distance_to_boundary(out)
    if domain.mesh.params["kind"] == "hallway":
        np.testing.assert_allclose(d, _segment_distance(x, HALLWAY_POLYGON), rtol=1e-10)
        np.testing.assert_allclose(d_out, _segment_distance(out, HALLWAY_POLYGON), rtol=1e-10)
    else:
        e = domain.points[domain.boundary_edges]
        chord2 = np.max(np.sum((e[:, 0] - e[:, 1]) ** 2, 1))
        sagitta = 1 - np.sqrt(1 - chord2 / 4) + 1e-12  # of the longest chord of the unit circle
        r = np.linalg.norm(x, axis=1)
        assert np.all((d <= 1 - r + 1e-12) & (d >= 1 - r - sagitta))
        r_out = np.linalg.norm(out, axis=1)
        assert np.all((d_out >= r_out - 1 - 1e-12) & (d_out <= r_out - 1 + sagitta))


def _shoelace(poly) -> float:
    p = np.asarray(poly)
    return 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))


def test_lumped_weights_sum_to_the_area(domain):
    w = domain.weights
    assert np.all(w > 0)
    assert w.sum() == pytest.approx(domain.area, rel=1e-12)
    if domain.mesh.params["kind"] == "hallway":
        assert domain.area == pytest.approx(_shoelace(HALLWAY_POLYGON), rel=1e-12)
    else:  # inscribed polygon of the unit disk
        assert 0.95 * np.pi < domain.area < np.pi


def test_hallway_groups():
    mesh = load_mesh("hallway", TINY_H["hallway"])
    assert set(mesh.edge_groups) == {"wall", *HALLWAY_INLETS, *HALLWAY_OUTLETS}
    for name in (*HALLWAY_INLETS, *HALLWAY_OUTLETS):
        edges = mesh.edge_groups[name]
        length = np.linalg.norm(np.diff(mesh.points[edges], axis=1), axis=-1).sum()
        # corridors are 1 wide, the two room windows 0.5
        assert length == pytest.approx({"outlet_1": 0.5, "outlet_5": 0.5}.get(name, 1.0))


@pytest.mark.parametrize("h", [0.0, -0.1, float("nan"), float("inf")])
def test_nonpositive_mesh_size_refused(h):
    with pytest.raises(UserInputError, match="positive"):
        load_mesh("circle", h)


@pytest.mark.parametrize("kind,h", [("circle", 1e-4), ("circle", 5.0), ("hallway", 1e-3)])
def test_absurd_mesh_size_refused(kind, h):
    with pytest.raises(UserInputError, match="sensible range"):
        load_mesh(kind, h)


def test_unknown_geometry_lists_known():
    with pytest.raises(UserInputError, match="known: circle, hallway"):
        load_mesh("square")


@pytest.mark.parametrize("damage", ["garbage", "inconsistent"])
def test_corrupt_mesh_cache_is_rebuilt(tmp_path, monkeypatch, damage):
    monkeypatch.setenv("INFOTAXIS_BENCH_CACHE", str(tmp_path))
    first = load_mesh("circle", 0.3)
    (path,) = (tmp_path / "meshes").glob("circle-*.npz")
    if damage == "garbage":
        path.write_bytes(b"not an npz file")
    else:
        from infotaxis_bench.paths import save_checked_npz  # a true checksum: the checks still bite

        save_checked_npz(
            path, {"points": first.points, "triangles": first.triangles + len(first.points)}
        )
    with pytest.warns(UserWarning, match="corrupt"):
        again = load_mesh("circle", 0.3)
    np.testing.assert_array_equal(again.points, first.points)
    np.testing.assert_array_equal(again.triangles, first.triangles)
    # the rebuilt file is good again: no warning on the next load
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_mesh("circle", 0.3)


def test_export_for_paraview_round_trips(tmp_path):
    import meshio

    from infotaxis_bench.geometry import Domain

    dom = Domain.build("circle", 0.2)
    u = dom.points[:, 0] ** 2
    path = tmp_path / "circle.vtu"
    dom.export(str(path), {"u": u})
    back = meshio.read(path)
    np.testing.assert_allclose(back.points[:, :2], dom.points)
    np.testing.assert_array_equal(back.cells_dict["triangle"], dom.triangles)
    np.testing.assert_allclose(back.point_data["u"], u)
