"""Studies: compare arms (surrogate x posterior x acquisition x controller) over many trials.

`Study(...).run(executor="serial" | "processes" | "dask", out="PATH.nc")` returns an
`xarray.Dataset` whose schema is documented in `studies.results`.
"""

from __future__ import annotations

from .arm import DEFAULT_POSTERIOR, Arm
from .loader import load_study
from .results import ERROR_METRIC, STUDY_TYPE, build_dataset, final_error
from .runner import EXECUTORS, run_study
from .spec import INITS, Study
from .storage import TrialStore
from .trial import Context, build_context, initial_positions, run_trial, trial_seed

__all__ = [
    "DEFAULT_POSTERIOR",
    "ERROR_METRIC",
    "EXECUTORS",
    "INITS",
    "STUDY_TYPE",
    "Arm",
    "Context",
    "Study",
    "TrialStore",
    "build_context",
    "build_dataset",
    "final_error",
    "initial_positions",
    "load_study",
    "run_study",
    "run_trial",
    "trial_seed",
]
