"""Datasets of solved instances (xarray / netCDF)."""

from .generate import generate, load_dataset, to_dataset, write_dataset

__all__ = ["generate", "load_dataset", "to_dataset", "write_dataset"]
