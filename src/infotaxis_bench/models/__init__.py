"""Surrogates: the exact-physics reference and the learned CNWF / transformer models.

Importing this package registers every surrogate in `SURROGATES`.
"""

from .base import SURROGATES, load_surrogate

try:
    from . import exact  # noqa: F401  (registers 'exact')
except ImportError:  # pragma: no cover
    pass
from . import zoo  # noqa: F401  (registers 'cnwf', 'transformer')

__all__ = ["SURROGATES", "load_surrogate"]
