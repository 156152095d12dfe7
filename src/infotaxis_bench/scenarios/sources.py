"""Source prior: n ~ U{1..max} Gaussian bumps, centres uniform in Omega at a margin from walls.

`f(x) = sum_k a_k exp(-|x - c_k|^2 / (2 w^2))`, normalised so that `sum_i m_i f_i = 1`
(a density on the mesh, `m` the lumped node weights). The margin from the boundary is one
width `w`.
"""

from __future__ import annotations

import numpy as np

from ..errors import UserInputError
from ..geometry import Domain


def sample_source_params(
    domain: Domain,
    rng: np.random.Generator,
    max_sources: int,
    width: float,
    amplitude_range: tuple[float, float],
    n_sources: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Centres `(k, 2)` and amplitudes `(k,)`; k ~ U{1..max_sources} unless given."""
    if n_sources is None:
        k = int(rng.integers(1, max_sources + 1))
    else:
        k = int(n_sources)
        if not 1 <= k <= 5:
            raise UserInputError(f"n_sources must be in 1..5, got {n_sources}")
    lo, hi = domain.points.min(0), domain.points.max(0)
    centres = np.empty((0, 2))
    for _ in range(1000):
        cand = lo + (hi - lo) * rng.random((8 * k, 2))
        ok = domain.contains(cand)
        cand = cand[ok]
        if len(cand):
            cand = cand[domain.distance_to_boundary(cand) >= width]
        centres = np.vstack([centres, cand])
        if len(centres) >= k:
            break
    else:  # pragma: no cover - only for absurd widths
        raise UserInputError(f"cannot place sources of width {width} at that margin from the walls")
    amps = rng.uniform(*amplitude_range, size=k)
    return centres[:k], amps


def gaussian_sources(
    domain: Domain, centres: np.ndarray, amplitudes: np.ndarray, width: float
) -> np.ndarray:
    """Nodal source density `(n,)` with unit integral."""
    x = domain.points
    d2 = np.sum((x[:, None, :] - np.asarray(centres)[None]) ** 2, axis=-1)
    f = np.exp(-d2 / (2 * width**2)) @ np.asarray(amplitudes)
    return f / (domain.weights @ f)
