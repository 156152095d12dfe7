"""Meshes (gmsh) and the discrete domain (point location, interpolation, projection)."""

from .domain import Domain
from .geodesic import Geodesic
from .mesh import (
    DEFAULT_H,
    HALLWAY_INLETS,
    HALLWAY_OUTLETS,
    HALLWAY_POLYGON,
    MeshData,
    load_mesh,
    mesh_hash,
)

__all__ = [
    "DEFAULT_H",
    "Domain",
    "Geodesic",
    "HALLWAY_INLETS",
    "HALLWAY_OUTLETS",
    "HALLWAY_POLYGON",
    "MeshData",
    "load_mesh",
    "mesh_hash",
]
