"""Finite elements: basix-based vectorised assembly, advection-diffusion and Stokes."""

from .advection_diffusion import AdvectionDiffusion
from .fem import CellGeometry, P1Space, reference_tabulation, scatter
from .stokes import (
    StokesSolution,
    TaylorHoodSpace,
    mean_speed,
    solve_stokes,
    stokes_flow,
    stokes_velocity,
)

__all__ = [
    "AdvectionDiffusion",
    "CellGeometry",
    "P1Space",
    "StokesSolution",
    "TaylorHoodSpace",
    "mean_speed",
    "reference_tabulation",
    "scatter",
    "solve_stokes",
    "stokes_flow",
    "stokes_velocity",
]
