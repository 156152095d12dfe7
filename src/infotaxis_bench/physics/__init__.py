"""Finite elements: basix-based vectorised assembly, advection-diffusion and Stokes."""

from .advection_diffusion import AdvectionDiffusion
from .fem import CellGeometry, P1Space, reference_tabulation, scatter

__all__ = ["AdvectionDiffusion", "CellGeometry", "P1Space", "reference_tabulation", "scatter"]
