"""Shortest paths inside Omega (`geometry.geodesic`) against analytic distances.

The shapes: a straight corridor (the distance is the straight line) and a room split by one
wall from the floor up to 0.6 of its height (the distance from one side to the other goes round
the wall's end: two straight legs and the wall's thickness). Meshes are structured with jittered
interior nodes (no gmsh), refined three times.
"""

from __future__ import annotations

import numpy as np
import pytest

from infotaxis_bench.errors import UserInputError
from infotaxis_bench.geometry import Domain, MeshData
from infotaxis_bench.geometry.geodesic import (
    Geodesic,
    advance,
    geodesic,
    points_along,
    polyline_length,
)

WALL = ((0.95, 1.05), (0.0, 0.6))  # x range, y range of the wall in the 2 x 1 room


def grid(nx, ny, lx=2.0, ly=1.0, jitter=0.25, seed=0, holes=()) -> Domain:
    """A jittered structured mesh of `[0, lx] x [0, ly]` with the cells inside each
    axis-aligned `holes` rectangle removed (their edges are mesh lines; nodes on them stay)."""
    x, y = np.meshgrid(np.linspace(0, lx, nx + 1), np.linspace(0, ly, ny + 1), indexing="ij")
    pts = np.column_stack([x.ravel(), y.ravel()])
    idx = np.arange((nx + 1) * (ny + 1)).reshape(nx + 1, ny + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    tri = np.vstack([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    eps = 1e-9
    px, py = pts[:, 0], pts[:, 1]
    fixed = (px < eps) | (px > lx - eps) | (py < eps) | (py > ly - eps)
    cen = pts[tri].mean(1)
    for (x0, x1), (y0, y1) in holes:
        fixed |= (px > x0 - eps) & (px < x1 + eps) & (py > y0 - eps) & (py < y1 + eps)
        inside = (cen[:, 0] > x0) & (cen[:, 0] < x1) & (cen[:, 1] > y0) & (cen[:, 1] < y1)
        tri, cen = tri[~inside], cen[~inside]
    rng = np.random.default_rng(seed)
    step = np.array([lx / nx, ly / ny])
    pts[~fixed] += jitter * step * rng.uniform(-1, 1, (int((~fixed).sum()), 2))
    used = np.unique(tri)
    remap = np.full(len(pts), -1)
    remap[used] = np.arange(len(used))
    pts, tri = pts[used], remap[tri]
    e = np.sort(tri[:, [[0, 1], [1, 2], [2, 0]]].reshape(-1, 2), axis=1)
    u, cnt = np.unique(e, axis=0, return_counts=True)
    return Domain(MeshData(pts, tri, {"wall": u[cnt == 1]}))


def inside_everywhere(domain, path, spacing=1e-3) -> bool:
    """Every point of the polyline, sampled at `spacing`, lies in Omega (closed)."""
    p = np.asarray(path)
    for a, b in zip(p[:-1], p[1:], strict=True):
        m = max(2, int(np.ceil(np.linalg.norm(b - a) / spacing)))
        t = np.linspace(0, 1, m)[:, None]
        if not domain.contains(a + t * (b - a)).all():
            return False
    return True


def around_wall(a, b):
    """The analytic shortest distance from `a` to `b` on either side of `WALL`."""
    (x0, x1), (_, y1) = WALL
    c0, c1 = np.array([x0, y1]), np.array([x1, y1])
    return np.linalg.norm(a - c0) + (x1 - x0) + np.linalg.norm(c1 - b)


@pytest.mark.parametrize("n", [20, 40, 80])
def test_corridor_straight_line(n):
    dom = grid(2 * n, n)
    geo = Geodesic(dom)
    x = np.array([[0.1, 0.23], [0.31, 0.8]])
    ends = np.flatnonzero(dom.points[:, 0] > 2 - 1e-9)[[n // 3, 2 * n // 3]]
    exact = np.linalg.norm(dom.points[ends] - x, axis=1)
    pulled = np.array([polyline_length(p) for p in geo.paths(x, ends)])
    np.testing.assert_allclose(pulled, exact, rtol=0.02)
    graph = geo.field(x)[[0, 1], ends]
    assert np.all(graph >= exact * (1 - 1e-12))  # graph paths are real paths: never shorter
    assert np.all(graph <= exact * 1.06)  # the zig-zag bias the flip diagonals keep small


@pytest.mark.parametrize("n", [20, 40, 80])
def test_round_a_wall_end(n):
    dom = grid(2 * n, n, holes=[WALL])
    geo = Geodesic(dom)
    x = np.array([[0.5, 0.3], [0.2, 0.1]])
    targets = np.array([[1.5, 0.3], [1.8, 0.45]])
    nodes = np.argmin(np.linalg.norm(dom.points[None] - targets[:, None], axis=-1), axis=1)
    exact = np.array([around_wall(x[r], dom.points[nodes[r]]) for r in range(2)])
    paths = geo.paths(x, nodes)
    np.testing.assert_allclose([polyline_length(p) for p in paths], exact, rtol=0.02)
    for r, p in enumerate(paths):
        assert inside_everywhere(dom, p)
        np.testing.assert_array_equal(p[0], x[r])
        np.testing.assert_array_equal(p[-1], dom.points[nodes[r]])
    # the straight line crosses the wall: distances are not Euclidean
    assert np.all(exact > np.linalg.norm(dom.points[nodes] - x, axis=1) * 1.05)
    graph = geo.field(x)[[0, 1], nodes]
    assert np.all((graph >= exact * (1 - 1e-12)) & (graph <= exact * 1.06))


def test_route_to_a_point_and_path_ends():
    dom = grid(40, 20, holes=[WALL])
    geo = geodesic(dom)
    assert geodesic(dom) is geo  # cached per domain
    x = np.array([[0.5, 0.3], [0.2, 0.8]])
    y = np.array([[1.5, 0.31], [0.4, 0.7]])
    paths = geo.route(x, y)
    np.testing.assert_allclose(polyline_length(paths[0]), around_wall(x[0], y[0]), rtol=0.02)
    assert len(paths[1]) == 2  # in sight: the straight step
    for p, a, b in zip(paths, x, y, strict=True):
        np.testing.assert_array_equal(p[0], a)
        np.testing.assert_array_equal(p[-1], b)
        assert inside_everywhere(dom, p)


def test_advance_and_points_along():
    p = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0]])
    np.testing.assert_allclose(advance(p, 0.5), [[0, 0], [0.5, 0]])
    np.testing.assert_allclose(advance(p, 2.0), [[0, 0], [1, 0], [1, 1]])
    np.testing.assert_array_equal(advance(p, 5.0), p)
    np.testing.assert_allclose(points_along(p, 1.0), [[1, 0], [1, 1]])
    assert points_along(p, 4.0).shape == (0, 2)


def test_disconnected_mesh_refused():
    a = grid(4, 2, lx=1.0, jitter=0.0)
    b = grid(4, 2, lx=1.0, jitter=0.0)
    pts = np.vstack([a.points, b.points + [2.0, 0.0]])
    tri = np.vstack([a.triangles, b.triangles + a.n])
    edges = np.vstack([a.boundary_edges, b.boundary_edges + a.n])
    dom = Domain(MeshData(pts, tri, {"wall": edges}))
    geo = Geodesic(dom)
    assert geo.n_parts == 2
    with pytest.raises(UserInputError, match=r"2 disconnected parts \(of 15, 15 nodes\)"):
        geo.check_connected("arm 'x'")
    with pytest.raises(UserInputError, match="cannot reach"):
        geo.paths(np.array([[0.5, 0.5]]), [a.n + 3])
    assert geo.paths(np.array([[0.5, 0.5]]), [a.n + 3], strict=False) == [None]
