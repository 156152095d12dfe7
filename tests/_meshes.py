"""Structured triangle meshes for convergence tests (no gmsh needed, exact refinement).

`rectangle(nx, ny, lx, ly, jitter, seed)` returns `points (n, 2)`, CCW `triangles (c, 3)` and
boundary edge groups `bottom`, `right`, `top`, `left` (each `(e, 2)` vertex pairs). `jitter`
moves interior vertices by up to that fraction of the cell size (seeded), which breaks the
superconvergence a perfectly regular mesh shows.
"""

from __future__ import annotations

import numpy as np


def rectangle(
    nx: int, ny: int, lx: float = 1.0, ly: float = 1.0, jitter: float = 0.0, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    x, y = np.meshgrid(np.linspace(0, lx, nx + 1), np.linspace(0, ly, ny + 1), indexing="ij")
    points = np.column_stack([x.ravel(), y.ravel()])
    idx = np.arange((nx + 1) * (ny + 1)).reshape(nx + 1, ny + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    triangles = np.vstack([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    if jitter:
        inner = np.ones((nx + 1, ny + 1), dtype=bool)
        inner[[0, -1], :] = inner[:, [0, -1]] = False
        inner = inner.ravel()
        rng = np.random.default_rng(seed)
        step = np.array([lx / nx, ly / ny])
        points[inner] += jitter * step * rng.uniform(-1, 1, (int(inner.sum()), 2))
    groups = {
        "bottom": np.column_stack([idx[:-1, 0], idx[1:, 0]]),
        "right": np.column_stack([idx[-1, :-1], idx[-1, 1:]]),
        "top": np.column_stack([idx[1:, -1], idx[:-1, -1]]),
        "left": np.column_stack([idx[0, 1:], idx[0, :-1]]),
    }
    return points, triangles, groups


def fitted_rate(h: list[float], err: list[float]) -> float:
    """Least-squares slope of log(err) against log(h)."""
    return float(np.polyfit(np.log(h), np.log(err), 1)[0])


def p1_errors(domain, u: np.ndarray, exact, exact_grad) -> tuple[float, float, float]:
    """`(h, L2 error, H1-seminorm error)` of the nodal P1 field `u` on `domain` against the
    functions `exact(x)` and `exact_grad(x)`, by degree-6 quadrature on every cell; `h` the
    mean cell size `sqrt(2 area / cells)`."""
    import basix

    from infotaxis_bench.physics.fem import reference_tabulation

    xq, wq = basix.make_quadrature(basix.CellType.triangle, 6)
    _, phi, _ = reference_tabulation(1, 6)
    geo = domain.space.geometry
    X = geo.quadrature_points(np.asarray(xq))
    dx = wq[None, :] * geo.detJ[:, None]
    uq = np.einsum("qa,ca->cq", phi, u[domain.triangles])
    gq = domain.space.cell_gradients(u)[:, None, :]
    return (
        float(np.sqrt(2 * domain.area / len(domain.triangles))),
        float(np.sqrt(np.sum(dx * (uq - exact(X)) ** 2))),
        float(np.sqrt(np.sum(dx[..., None] * (gq - exact_grad(X)) ** 2))),
    )
