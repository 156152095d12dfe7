"""Geodesic distances and paths (`geometry.geodesic`): accuracy and time per iteration.

Backs the section "Robots that travel: geodesic timing" of reports/benchmarks.md (issue 43).

    python benchmarks/bench_geodesic.py [--repeat 20]

Three parts:

1. Accuracy against analytic distances on a jittered structured mesh of a 2 x 1 room split by
   a wall from the floor to 0.6 (the way round the wall's end): the graph distance on the mesh
   edges alone, with the flip diagonals (what the bench uses), and the pulled path.
2. One iteration of a team of 5 robots on the hallway mesh (default size): the distance field
   from the 5 robots to every node (what a budget and `travel_cost` need) plus the 5 pulled
   paths to their sites (what a move needs). Target: under 20 ms.
3. The same on the lab floor plan (examples/lab/lab.toml) meshed to about 20,000 nodes: a
   user mesh. Target: under 0.5 s.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))


def wall_accuracy() -> list[str]:
    import scipy.sparse as sp
    from scipy.sparse.csgraph import dijkstra
    from test_travel_geodesic import WALL, around_wall, grid

    from infotaxis_bench.geometry.geodesic import Geodesic, polyline_length

    lines = [
        "| mesh nodes | edges only | edges + flip diagonals | pulled path |",
        "|---|---|---|---|",
    ]
    rng = np.random.default_rng(0)
    for n in (20, 40, 80):
        dom = grid(2 * n, n, holes=[WALL])
        geo = Geodesic(dom)
        # starts on the left of the wall, ends on the right (nodes), 50 pairs
        left = np.flatnonzero((dom.points[:, 0] < 0.8) & (dom.points[:, 1] < 0.55))
        right = np.flatnonzero((dom.points[:, 0] > 1.2) & (dom.points[:, 1] < 0.55))
        a, b = rng.choice(left, 50), rng.choice(right, 50)
        x = dom.points[a]
        exact = np.array([around_wall(x[i], dom.points[b[i]]) for i in range(50)])
        e = geo.graph.tocoo()
        is_edge = np.zeros(e.nnz, dtype=bool)
        edges = {
            tuple(v)
            for v in np.sort(dom.triangles[:, [[0, 1], [1, 2], [2, 0]]], -1).reshape(-1, 2).tolist()
        }
        is_edge = np.array(
            [(min(i, j), max(i, j)) in edges for i, j in zip(e.row, e.col, strict=True)]
        )
        plain = sp.csr_matrix((e.data[is_edge], (e.row[is_edge], e.col[is_edge])), shape=e.shape)
        d_plain = dijkstra(plain, indices=a)[np.arange(50), b]
        d_flip = dijkstra(geo.graph, indices=a)[np.arange(50), b]
        pulled = np.array([polyline_length(p) for p in geo.paths(x, b)])

        def err(d):
            r = d / exact - 1
            return f"{100 * r.mean():.2f} % (max {100 * r.max():.2f} %)"

        lines.append(f"| {dom.n} | {err(d_plain)} | {err(d_flip)} | {err(pulled)} |")
    return lines


def team_iteration(domain, repeat: int, R: int = 5, seed: int = 0) -> tuple[float, float, float]:
    """Median seconds of (distance field, pulled paths, both) for R robots at random inner
    points heading for R random nodes, the geodesic structure built beforehand."""
    from infotaxis_bench.geometry.geodesic import geodesic

    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    geo = geodesic(domain)
    build = time.perf_counter() - t0
    inner = np.flatnonzero(~domain.boundary)
    field_t, path_t = [], []
    for _ in range(repeat):
        x = domain.points[rng.choice(inner, R)] + 1e-4
        x = domain.project_inside(x)
        sites = rng.choice(domain.n, R)
        t0 = time.perf_counter()
        geo.field(x)
        t1 = time.perf_counter()
        geo.paths(x, sites)
        t2 = time.perf_counter()
        field_t.append(t1 - t0)
        path_t.append(t2 - t1)
    f, p = float(np.median(field_t)), float(np.median(path_t))
    return build, f, p


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--lab-h", type=float, default=0.042, help="mesh size of the lab plan")
    args = ap.parse_args()
    from infotaxis_bench.scenarios import get_scenario

    print(f"python {platform.python_version()}, {platform.machine()}, {platform.processor() or ''}")
    print("\n1. Round a wall's end: relative error of the distance, mean (max) over 50 pairs\n")
    print("\n".join(wall_accuracy()))
    print("\n2-3. One team iteration, 5 robots (median over repeats)\n")
    print("| mesh | nodes | build (once, s) | distance field (ms) | 5 paths (ms) | total (ms) |")
    print("|---|---|---|---|---|---|")
    meshes = [
        ("hallway (default)", get_scenario("hallway").domain),
        (
            f"lab.toml, h = {args.lab_h}",
            get_scenario(str(REPO / "examples/lab/lab.toml"), h=args.lab_h).domain,
        ),
    ]
    for name, dom in meshes:
        build, f, p = team_iteration(dom, args.repeat)
        print(
            f"| {name} | {dom.n} | {build:.3f} | {1e3 * f:.1f} | {1e3 * p:.1f} | "
            f"{1e3 * (f + p):.1f} |"
        )


if __name__ == "__main__":
    main()
