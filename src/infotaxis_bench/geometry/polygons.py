"""Plane polygons: vertices read and checked (`as_polygon`, `check_simple`: closed, simple,
non-degenerate), segments, signed area, point-in-polygon and distance to the boundary. The
floor plan (`floor_plan.py`), the TOML plan's reader and the admissible region build on them.
"""

from __future__ import annotations

import numpy as np

from ..config import has_bool
from ..errors import UserInputError


def _cross(o: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (
        b[..., 0] - o[..., 0]
    )


def signed_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def segments(poly: np.ndarray) -> np.ndarray:
    """Segments `(m, 2, 2)` of a closed polygon `(m, 2)`: segment j is vertex j -> j + 1."""
    return np.stack([poly, np.roll(poly, -1, axis=0)], axis=1)


def _segments_touch(s: np.ndarray, t: np.ndarray, tol: float) -> np.ndarray:
    """Bool `(a, b)`: segment `s[i]` and `t[j]` intersect or come within `tol` (closed)."""
    p, q = s[:, None, 0], s[:, None, 1]
    r, u = t[None, :, 0], t[None, :, 1]
    d1, d2 = _cross(p, q, r), _cross(p, q, u)
    d3, d4 = _cross(r, u, p), _cross(r, u, q)
    proper = (d1 * d2 < 0) & (d3 * d4 < 0)

    def point_seg(x, a, b):  # distance of points x to segments a-b (broadcast)
        ab = b - a
        L = np.maximum(np.sum(ab * ab, -1), 1e-300)
        tt = np.clip(np.sum((x - a) * ab, -1) / L, 0, 1)
        return np.linalg.norm(a + tt[..., None] * ab - x, axis=-1)

    near = (
        (point_seg(r, p, q) <= tol)
        | (point_seg(u, p, q) <= tol)
        | (point_seg(p, r, u) <= tol)
        | (point_seg(q, r, u) <= tol)
    )
    return proper | near


def as_polygon(what: str, value) -> np.ndarray:
    """Vertices `(m, 2)` of a polygon given as `[[x, y], ...]` (closing vertex optional)."""
    if has_bool(value):
        raise UserInputError(f"{what} must be a list of [x, y] pairs of numbers, not booleans")
    try:
        poly = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise UserInputError(f"{what} must be a list of [x, y] pairs of numbers") from None
    if poly.ndim != 2 or poly.shape[1] != 2:
        raise UserInputError(f"{what} must be a list of [x, y] pairs, got shape {poly.shape}")
    if not np.all(np.isfinite(poly)):
        raise UserInputError(f"{what} has NaN or infinite coordinates")
    if len(poly) >= 2 and np.array_equal(poly[0], poly[-1]):
        poly = poly[:-1]  # an explicitly closed polygon
    if len(poly) < 3:
        raise UserInputError(
            f"{what} is not a closed polygon: it needs at least 3 distinct vertices, got "
            f"{len(poly)}"
        )
    return poly


def check_simple(what: str, poly: np.ndarray, tol: float) -> None:
    """Refuse repeated vertices, zero area and self-intersection (one line, naming segments)."""
    seg = segments(poly)
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
    if np.any(length <= tol):
        j = int(np.argmin(length))
        raise UserInputError(
            f"{what} is not a closed simple polygon: segment {j} has zero length (vertex "
            f"{j} {poly[j].tolist()} is repeated)"
        )
    m = len(poly)
    hit = _segments_touch(seg, seg, tol)
    i, j = np.triu_indices(m, 1)
    adjacent = (j == i + 1) | ((i == 0) & (j == m - 1))
    bad = hit[i, j] & ~adjacent
    # adjacent segments may only share their common vertex: a fold back along the previous
    # segment is an overlap
    a, b = seg[:, 1] - seg[:, 0], np.roll(seg[:, 1] - seg[:, 0], -1, axis=0)
    cosang = np.sum(a * b, 1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    folded = (np.abs(_cross(np.zeros(2), a, b)) <= tol * np.linalg.norm(a, axis=1)) & (cosang < 0)
    if np.any(bad) or np.any(folded):
        if np.any(bad):
            k = int(np.flatnonzero(bad)[0])
            pair = (int(i[k]), int(j[k]))
        else:
            k = int(np.flatnonzero(folded)[0])
            pair = (k, (k + 1) % m)
        raise UserInputError(
            f"{what} is self-intersecting: segments {pair[0]} and {pair[1]} cross or overlap "
            "(list the vertices in order along the boundary, without crossings)"
        )
    if abs(signed_area(poly)) <= tol * tol:
        raise UserInputError(f"{what} has zero area")


def points_in_polygon(x: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Bool `(k,)`: points `x (k, 2)` strictly inside `poly (m, 2)` (even-odd rule)."""
    from matplotlib.path import Path as MplPath

    return MplPath(poly).contains_points(np.atleast_2d(x))


def distance_to_polygon(x: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance `(k,)` of points `x (k, 2)` to the boundary of `poly`."""
    seg = segments(poly)
    a, b = seg[None, :, 0], seg[None, :, 1]
    xx = np.atleast_2d(x)[:, None, :]
    ab = b - a
    t = np.clip(np.sum((xx - a) * ab, -1) / np.sum(ab * ab, -1), 0, 1)
    return np.min(np.linalg.norm(a + t[..., None] * ab - xx, axis=-1), axis=1)
