"""Training-time observation sets drawn from dataset fields.

Defaults (documented in docs/models.md): m log-uniform over 5..150 sensors per set (`m_dist`
"loguniform": every decade of sensor counts equally often, so sets of 100 readings are seen as
well as sets of 10; "uniform" draws U{lo..hi}, the arch-1 models' U{5..40}), positions uniform in
Omega (a cell with probability proportional to its area, then a uniform point in it), readings
`u(x) + N(0, sigma^2)` with sigma = 0.02 in field units (the scenario's sensor noise).

`layout="mixed"` draws half of the sets clustered instead: 1-3 centres uniform in Omega, each
sensor near one of them (Gaussian offset of 0.08 x the domain's diameter, projected inside).
Active sensing places readings in clusters, and an encoder trained on uniform sets alone reads
such sets worse (measured: reports/benchmarks.md, "BALD on the calibrated CNWF predictive").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import UserInputError
from ..geometry import Domain


@dataclass
class ObservationSampler:
    domain: Domain
    m_range: tuple[int, int] = (5, 150)
    sigma: float = 0.02
    layout: str = "uniform"
    m_dist: str = "loguniform"

    LAYOUTS = ("uniform", "mixed")
    M_DISTS = ("uniform", "loguniform")
    CLUSTER_RADIUS = 0.08  # x the domain's diameter
    MAX_CLUSTERS = 3

    def __post_init__(self) -> None:
        if self.layout not in self.LAYOUTS:
            raise UserInputError(
                f"sensor layout must be one of {self.LAYOUTS}, got {self.layout!r}"
            )
        if self.m_dist not in self.M_DISTS:
            raise UserInputError(
                f"sensor-count distribution must be one of {self.M_DISTS}, got {self.m_dist!r}"
            )
        area = self.domain.space.geometry.detJ / 2
        self._p = area / area.sum()

    def counts(self, rng: np.random.Generator, size: int) -> np.ndarray:
        """Sensor counts `(size,)` in `m_range`, from `m_dist`."""
        lo, hi = self.m_range
        if self.m_dist == "uniform":
            return rng.integers(lo, hi + 1, size=size)
        m = np.floor(np.exp(rng.uniform(np.log(lo), np.log(hi + 1), size=size))).astype(int)
        return np.clip(m, lo, hi)

    def points(self, rng: np.random.Generator, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`k` uniform points in Omega: coordinates `(k, 2)`, cells `(k,)`, barycentric `(k, 3)`."""
        cells = rng.choice(len(self._p), size=k, p=self._p)
        r1, r2 = rng.random(k), rng.random(k)
        s = np.sqrt(r1)
        bary = np.column_stack([1 - s, s * (1 - r2), s * r2])
        x = np.einsum("kv,kvd->kd", bary, self.domain.points[self.domain.triangles[cells]])
        return x, cells, bary

    def clustered(self, rng: np.random.Generator, k: int):
        """`k` points around 1..MAX_CLUSTERS uniform centres; same returns as `points`."""
        centres = self.points(rng, int(rng.integers(1, self.MAX_CLUSTERS + 1)))[0]
        which = rng.integers(0, len(centres), size=k)
        r = self.CLUSTER_RADIUS * self.domain.diameter
        x = self.domain.project_inside(centres[which] + r * rng.standard_normal((k, 2)))
        cells, bary = self.domain.locate(x)
        lost = cells < 0  # not expected after project_inside; drawn uniformly instead
        if lost.any():
            x[lost], cells[lost], bary[lost] = self.points(rng, int(lost.sum()))
        return x, cells, bary

    def sample(self, rng: np.random.Generator, u: np.ndarray, m: int | np.ndarray | None = None):
        """Sensor sets for fields `u (B, n)`: padded `x (B, K, 2)`, `d (B, K)`, `mask (B, K)`."""
        B = len(u)
        if m is None:
            m = self.counts(rng, B)
        m = np.broadcast_to(np.asarray(m), (B,))
        K = int(m.max())
        x = np.zeros((B, K, 2))
        d = np.zeros((B, K))
        mask = np.zeros((B, K), dtype=bool)
        for b in range(B):
            draw = self.points
            if self.layout == "mixed" and rng.random() < 0.5:  # "uniform" draws no extra number
                draw = self.clustered
            xb, cells, bary = draw(rng, int(m[b]))
            vals = np.einsum("kv,kv->k", bary, u[b][self.domain.triangles[cells]])
            x[b, : m[b]] = xb
            d[b, : m[b]] = vals + self.sigma * rng.standard_normal(m[b])
            mask[b, : m[b]] = True
        return x, d, mask
