"""Scenarios: a geometry, a family of flows and a source prior; `sample(rng) -> Instance`.

Units: lengths in the geometry's units (unit disk; hallway about 6 x 4), velocities scaled
to unit speed (circle) or unit mean speed over Omega (hallway), sources are densities
(integral 1), the field `u` is in the same units as the sensor readings; the sensor noise
`sigma` is an absolute standard deviation in field units (default 0.02, with typical field
peaks of 0.5-2).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ..config import is_integer, is_number
from ..errors import UserInputError
from ..geometry import Domain
from ..physics import AdvectionDiffusion
from ..registry import Registry
from .sources import gaussian_sources, sample_source_params

# A Gaussian bump narrower than this fraction of the mesh size falls between the nodes (its
# nodal values underflow to zero, and the source density is 0 / 0).
MIN_WIDTH_PER_H = 0.1
# The admissible region's raster (`models.generative.AdmissibleRegion`, step min(width,
# margin) / 8 over the region's bounding box): every point is located in the mesh and its
# wall distance computed (about 0.1 ms each), so beyond this many it takes minutes and GBs.
MAX_RASTER_POINTS = 1_000_000
RASTER_PER_WIDTH = 8  # raster steps per source width (AdmissibleRegion's default)


# Source amplitudes: the exact posterior's prior squares them, so 1e300 overflows to inf
# there (a ValueError in the trial); the source is normalised, so only their ratio matters.
AMPLITUDE_RANGE = (1e-100, 1e100)


def check_amplitudes(what: str, amp) -> None:
    """Refuse amplitudes outside `AMPLITUDE_RANGE` (`amp`: the checked pair min <= max)."""
    lo, hi = AMPLITUDE_RANGE
    if not (lo <= amp[0] and amp[1] <= hi):
        raise UserInputError(
            f"{what} must lie within {lo:g}..{hi:g}, got [{amp[0]:g}, {amp[1]:g}] (beyond it "
            "the posteriors' arithmetic overflows; the source is normalised, so only the "
            "ratio of the amplitudes matters: scale them to near 1)"
        )


def raster_points(lo, hi, step: float) -> float:
    """Points of a raster of step `step` over the box `lo..hi` (as `AdmissibleRegion` lays
    it out), as a float (no overflow for absurd steps)."""
    span = np.maximum(np.asarray(hi, dtype=float) - np.asarray(lo, dtype=float), 0.0)
    return float(np.prod(np.ceil(span / step) + 1))


def check_source_scale(
    width: float, margin: float | None, lo, hi, h: float, names=("source width", "margin")
) -> None:
    """Refuse, before anything is allocated, a source width (or margin) the mesh cannot
    resolve or whose admissible-region raster would exceed `MAX_RASTER_POINTS`. `lo`, `hi`:
    the region's bounding box; `h`: the mesh size; `names`: how the message names the width
    and the margin (a scenario file says `sources.width`)."""
    if width < MIN_WIDTH_PER_H * h:
        raise UserInputError(
            f"{names[0]} {width:g} is below what the mesh resolves (h = {h:g}): a bump "
            f"narrower than h / {1 / MIN_WIDTH_PER_H:g} = {MIN_WIDTH_PER_H * h:g} falls "
            "between the nodes; use a larger width or a finer mesh"
        )
    small = min(width, margin) if margin is not None and margin > 0 else width
    step = small / RASTER_PER_WIDTH
    count = raster_points(lo, hi, step)
    if count > MAX_RASTER_POINTS:
        dx, dy = (np.asarray(hi, dtype=float) - np.asarray(lo, dtype=float)).tolist()
        m = MAX_RASTER_POINTS - 1  # smallest step s with (dx / s + 1)(dy / s + 1) <= M
        s_min = ((dx + dy) + np.sqrt((dx + dy) ** 2 + 4 * m * dx * dy)) / (2 * m)
        which = names[0] if small == width else names[1]
        raise UserInputError(
            f"{which} {small:g} needs an admissible-region raster of about {count:.3g} points "
            f"(step {small:g} / {RASTER_PER_WIDTH} over the {dx:.4g} x {dy:.4g} box), more than "
            f"{MAX_RASTER_POINTS:,}; use a {which} of at least {RASTER_PER_WIDTH * s_min:.3g}"
        )


@dataclass(frozen=True)
class Flow:
    """One flow hypothesis: its parameters and its nodal P1 velocity `(n, 2)`."""

    params: dict
    velocity: np.ndarray
    direction: tuple[float, float] | None = None  # set for spatially constant flows


@dataclass
class Instance:
    """One solved problem: source `f (n,)`, field `u (n,)`, flow, and the true source centres."""

    domain: Domain
    f: np.ndarray
    u: np.ndarray
    flow: Flow
    source_xy: np.ndarray  # (k, 2)
    amplitudes: np.ndarray  # (k,)
    sigma: float = 0.02
    meta: dict = field(default_factory=dict)

    @property
    def velocity(self) -> np.ndarray:
        return self.flow.velocity

    def sense(
        self, x: np.ndarray, rng: np.random.Generator, sigma: float | None = None
    ) -> np.ndarray:
        """Noisy readings `u(x) + N(0, sigma^2)` at points `x (k, 2)` inside Omega."""
        s = self.sigma if sigma is None else float(sigma)
        if s < 0:
            raise UserInputError(f"sensor noise sigma must be >= 0, got {s}")
        clean = self.domain.interpolate(self.u, x)
        return clean + s * rng.standard_normal(clean.shape)


class Scenario(ABC):
    """Base class; subclasses set `name`, `flow_param`, defaults, and the flow family."""

    name: str = ""
    flow_param: str = ""
    default_width: float = 0.1

    def __init__(
        self,
        h: float | None = None,
        pe: float = 10.0,
        sigma: float = 0.02,
        max_sources: int = 5,
        width: float | None = None,
        amplitude_range: tuple[float, float] = (0.5, 1.5),
    ) -> None:
        def finite(v) -> bool:  # a number (never a boolean), finite
            return is_number(v) and bool(np.isfinite(v))

        if h is not None and not (finite(h) and h > 0):
            raise UserInputError(f"mesh size h must be a finite positive number, got {h!r}")
        if not (is_integer(max_sources) and 1 <= max_sources <= 5):
            raise UserInputError(f"max_sources must be an integer in 1..5, got {max_sources!r}")
        if not (finite(pe) and pe > 0):
            raise UserInputError(f"Peclet number must be a finite positive number, got {pe!r}")
        if not (finite(sigma) and sigma >= 0):
            raise UserInputError(f"sensor noise sigma must be a finite number >= 0, got {sigma!r}")
        if width is not None and not (finite(width) and width > 0):
            raise UserInputError(f"source width must be a finite positive number, got {width!r}")
        amp = tuple(amplitude_range) if isinstance(amplitude_range, list | tuple) else ()
        if not (len(amp) == 2 and all(finite(a) for a in amp) and 0 < amp[0] <= amp[1]):
            raise UserInputError(
                f"amplitude_range must be two finite numbers 0 < min <= max, got "
                f"{amplitude_range!r}"
            )
        check_amplitudes("amplitude_range", amp)
        self.h = h
        self.pe = float(pe)
        self.sigma = float(sigma)
        self.max_sources = int(max_sources)
        self.width = float(self.default_width if width is None else width)
        self.amplitude_range = (float(amp[0]), float(amp[1]))

    @cached_property
    def domain(self) -> Domain:
        return Domain.build(self.name, self.h)

    @cached_property
    def solver(self) -> AdvectionDiffusion:
        return AdvectionDiffusion(self.domain.space, self.domain.boundary, self.pe)

    @abstractmethod
    def sample_flow(self, rng: np.random.Generator) -> Flow: ...

    @abstractmethod
    def flow_hypotheses(self) -> list[Flow]:
        """A finite family of flows covering the prior (for the exact reference posterior)."""

    def solve(self, f: np.ndarray, flow: Flow) -> np.ndarray:
        if flow.direction is not None:
            return self.solver.solve(f, direction=flow.direction)
        return self.solver.solve(f, flow.velocity)

    def sample(self, rng: np.random.Generator, n_sources: int | None = None) -> Instance:
        """Draw a flow and 1..max_sources Gaussian sources (or exactly `n_sources`), solve."""
        flow = self.sample_flow(rng)
        xy, amp = sample_source_params(
            self.domain, rng, self.max_sources, self.width, self.amplitude_range, n_sources
        )
        f = gaussian_sources(self.domain, xy, amp, self.width)
        u = self.solve(f, flow)
        return Instance(self.domain, f, u, flow, xy, amp, self.sigma)

    def check_source_scale(self) -> None:
        """`check_source_scale` for this scenario's width on its mesh (margin: one width)."""
        d = self.domain
        h = float(d.mesh.params["h"])
        check_source_scale(self.width, None, d.points.min(0), d.points.max(0), h)

    def describe(self) -> dict:
        return {
            "scenario": self.name,
            "Pe": self.pe,
            "sigma": self.sigma,
            "mesh_h": float(self.domain.mesh.params["h"]),
            "mesh_hash": self.domain.hash,
            "source_width": self.width,
            "max_sources": self.max_sources,
        }


SCENARIOS: Registry[type[Scenario]] = Registry("scenario")
