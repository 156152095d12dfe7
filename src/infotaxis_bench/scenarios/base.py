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


def scenario_label(name) -> str:
    """A short name for file names and messages: a built-in's name, or a scenario file's label
    (its `name`, by default its stem: `examples/lab/lab.toml` -> `lab`); the content hash, not
    this label, tells files apart."""
    from .user import is_scenario_file, read_spec

    return read_spec(name).label if is_scenario_file(name) else str(name)


def get_scenario(name: str, **kwargs) -> Scenario:
    """Instantiate a registered scenario by name (unknown names list the known ones), or a
    user's scenario from a file path ending in `.toml`, `.geo` or `.msh` (`scenarios/user.py`)."""
    from .user import is_scenario_file, load_user_scenario

    if is_scenario_file(name):
        return load_user_scenario(name, **kwargs)
    return SCENARIOS.get(name)(**kwargs)
