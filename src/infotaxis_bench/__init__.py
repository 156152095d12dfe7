"""infotaxis_bench: define, run and compare active source-localization studies.

Reference method: CNWF-BALD (Shaffer et al., "Multi-robot Multi-source Localization in
Complex Flows with Physics-Preserving Environment Models").
"""

from __future__ import annotations

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("infotaxis-bench")
except PackageNotFoundError:  # running from a source tree without install
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
