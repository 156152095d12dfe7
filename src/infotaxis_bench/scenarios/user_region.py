"""The admissible source centres of a user's scenario, as the generative model's region type.

Inside Omega, at least `margin` from every wall and, if given, inside the polygon `region`
(where leaks can occur). `exact` applies the rule; `contains` (what the SMC sampler uses)
thresholds the bilinear interpolant of `min(signed distance to the walls, margin + signed
distance to the region's boundary)` on the raster of `AdmissibleRegion`, so both rules hold
at once up to the raster's interpolation error. A module of its own because it imports
`models.prior`, which a scenario file's parsing does not need.
"""

from __future__ import annotations

from functools import cached_property

import numpy as np

from ..geometry.polygons import distance_to_polygon, points_in_polygon
from ..models.prior import AdmissibleRegion


class SourceRegion(AdmissibleRegion):
    """`AdmissibleRegion(domain, margin)` narrowed to `polygon (m, 2)` (None: no region);
    raster step `min(margin, width) / 8` (`width / 8` at margin 0)."""

    def __init__(self, domain, width: float, margin: float, polygon=None) -> None:
        step = (min(margin, width) if margin > 0 else width) / 8
        super().__init__(domain, margin, raster=step)
        self.polygon = None if polygon is None else np.asarray(polygon, dtype=float)
        if self.polygon is not None:  # the region's box, within the domain's
            self.lo = np.maximum(self.lo, self.polygon.min(0))
            self.hi = np.minimum(self.hi, self.polygon.max(0))

    def exact(self, c: np.ndarray) -> np.ndarray:
        c = np.asarray(c, dtype=float).reshape(-1, 2)
        ok = super().exact(c)
        if self.polygon is not None and ok.any():
            ok[ok] = points_in_polygon(c[ok], self.polygon)
        return ok

    @cached_property
    def _raster(self) -> np.ndarray:
        R = super()._raster
        if self.polygon is None:
            return R
        nx, ny = R.shape
        gx = self.lo[0] + self.step * np.arange(nx)
        gy = self.lo[1] + self.step * np.arange(ny)
        pts = np.stack(np.meshgrid(gx, gy, indexing="ij"), -1).reshape(-1, 2)
        d = distance_to_polygon(pts, self.polygon)
        inside = np.where(points_in_polygon(pts, self.polygon), d, -d).reshape(nx, ny)
        return np.minimum(R, inside + self.width)  # >= width (the margin) iff both hold
