"""Surrogates: the exact-physics reference and the learned CNWF / transformer models.

Importing this package registers every surrogate in `SURROGATES`: `exact` at once, the learned
`cnwf` and `transformer` as promises (`Registry.register_lazy`) whose loaders, and torch, are
imported when one is first looked up.
"""

from .base import SURROGATES, load_surrogate

try:
    from . import exact  # noqa: F401  (registers 'exact')
except ImportError:  # pragma: no cover
    pass
for _name in ("cnwf", "transformer"):
    if _name not in SURROGATES:  # (`zoo` already imported has registered it)
        SURROGATES.register_lazy(_name, f"{__name__}.zoo")
del _name

__all__ = ["SURROGATES", "load_surrogate"]
