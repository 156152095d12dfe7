"""The report figures (seaborn / matplotlib) under one name: the figures by study type
(`figures_active.py`, `figures_gossip.py`, `figures_surrogate.py`) and the helpers they build
on (`plotting.py`: PNG rendering, mesh helpers).

Every figure is drawn from stored results only: it takes result datasets and returns a
`matplotlib.figure.Figure` built without pyplot (no global figure state, safe in worker
processes); `png_bytes` renders one. This module only gathers: every name here is defined in
one of those modules, and none of them imports this one.
"""

from .figures_active import error_curves, trial_map, utility_arm, utility_map, utility_positions
from .figures_gossip import gossip_errors, knowledge_vs_lag
from .figures_surrogate import surrogate_error_vs_m, surrogate_histograms
from .plotting import (
    DPI,
    SOURCE_CMAP,
    UTILITY_CMAP,
    boundary_edges,
    domain_of,
    pick_trial,
    png_bytes,
    points_of,
    triangulation,
    utility_gradient,
)

__all__ = [
    "DPI",
    "SOURCE_CMAP",
    "UTILITY_CMAP",
    "boundary_edges",
    "domain_of",
    "error_curves",
    "gossip_errors",
    "knowledge_vs_lag",
    "pick_trial",
    "png_bytes",
    "points_of",
    "surrogate_error_vs_m",
    "surrogate_histograms",
    "trial_map",
    "triangulation",
    "utility_arm",
    "utility_gradient",
    "utility_map",
    "utility_positions",
]
