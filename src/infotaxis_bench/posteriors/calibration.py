"""Predictive calibration of a learned posterior: field-spread inflation and model discrepancy.

Measured on the shipped models (reports/benchmarks.md, "Posterior quality"): MC-dropout draws
are over-confident. The sampled predictive of a reading, the mixture
`(1/ST) sum_st N(u_st(x), sigma^2)` that BALD, the fantasised-reading update and the log score
all use, misses held-out readings by the forward model's error (about 0.1 in field units on the
circle), five times the sensor noise sigma = 0.02, while the draws spread by less. Two numbers,
fitted on validation instances (never the test seed), correct the predictive:

* `inflation` alpha: field draws are scaled about their mean, `u'_st = mean + alpha (u_st - mean)`
  (both levels alike, so the split between source and forward-model uncertainty that BALD's
  two terms use keeps its proportions);
* `discrepancy` tau: model error treated as independent Gaussian noise, so the predictive's
  noise becomes `sqrt(sigma^2 + tau^2)` (the simplest form of Kennedy & O'Hagan's
  model-discrepancy term); `PosteriorSamples.sigma` carries it to the acquisitions.

Both maximise the mean held-out log predictive density (a proper scoring rule), once pooled
over the sensor counts and once per count (`CalibrationTable`, interpolated in log m; the file's
table is what `calibration="auto"` applies, at the number of readings of each call). Source
draws are left as drawn: the calibration is of the predictive.

A fitted calibration is a JSON file next to its checkpoint (`<checkpoint>.calibration.json`,
written by `infotaxis-bench calibrate`) holding the checkpoint's content digest: a file fitted
for other weights is refused. This module holds the calibration object, its scores and its
fit to given draws; drawing the validation data and running the fit is `validation.py`'s.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import UserInputError
from ..metrics import mixture_log_density, predictive_coverage
from ..paths import atomic_write, file_digest
from .base import PosteriorSamples

CALIBRATION_SUFFIX = ".calibration.json"
VALIDATION_SEED = 1  # the trainer's validation seed: never the test seed (2026)
BOUNDS = {"inflation": (0.25, 50.0), "discrepancy_over_sigma": (1e-3, 100.0)}


@dataclass(frozen=True)
class Calibration:
    inflation: float = 1.0
    discrepancy: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.inflation) and self.inflation > 0):
            raise UserInputError(f"calibration inflation must be > 0, got {self.inflation!r}")
        if not (math.isfinite(self.discrepancy) and self.discrepancy >= 0):
            raise UserInputError(f"calibration discrepancy must be >= 0, got {self.discrepancy!r}")

    def at(self, n_readings: int) -> Calibration:
        return self

    def apply(self, ps: PosteriorSamples) -> PosteriorSamples:
        mean = ps.field.mean(axis=(0, 1), keepdims=True)
        field = mean + self.inflation * (ps.field - mean)
        sigma = math.sqrt(ps.sigma**2 + self.discrepancy**2)
        info = {
            **ps.info,
            "calibration": {"inflation": self.inflation, "discrepancy": self.discrepancy},
        }
        return PosteriorSamples(ps.source, field, sigma, predictive=ps.predictive, info=info)


@dataclass(frozen=True)
class CalibrationTable:
    """Factors fitted per sensor count `m`; `at(n)` interpolates `log inflation` and the
    discrepancy linearly in `log n` between the fitted counts (held constant outside them).
    The forward model's error shrinks as readings inform the flow, so one pooled pair is too
    wide with many readings and too narrow with few (measured; reports/benchmarks.md)."""

    m: tuple[int, ...]
    inflation: tuple[float, ...]
    discrepancy: tuple[float, ...]

    def __post_init__(self) -> None:
        if not (len(self.m) == len(self.inflation) == len(self.discrepancy) >= 1):
            raise UserInputError("calibration table needs equally long m, inflation, discrepancy")
        if list(self.m) != sorted(set(self.m)) or min(self.m) < 1:
            raise UserInputError(f"calibration table m must be increasing and >= 1, got {self.m}")
        for a, t in zip(self.inflation, self.discrepancy, strict=True):
            Calibration(a, t)  # validates each pair

    def at(self, n_readings: int) -> Calibration:
        x = math.log(max(int(n_readings), 1))
        lm = np.log(self.m)
        a = math.exp(float(np.interp(x, lm, np.log(self.inflation))))
        return Calibration(a, float(np.interp(x, lm, self.discrepancy)))


def calibration_path(checkpoint: str | Path) -> Path:
    checkpoint = Path(checkpoint)
    return checkpoint.with_name(checkpoint.stem + CALIBRATION_SUFFIX)


def resolve(spec, surrogate) -> Calibration | CalibrationTable | None:
    """`None` (off), a `Calibration` or `CalibrationTable`, a dict `{inflation, discrepancy}`,
    `"auto"` (the file next to the surrogate's checkpoint) or a path to a calibration file
    (its per-m table when it has one)."""
    if spec is None or isinstance(spec, Calibration | CalibrationTable):
        return spec
    if isinstance(spec, dict):
        unknown = set(spec) - {"inflation", "discrepancy"}
        if unknown:
            raise UserInputError(
                f"calibration dict takes 'inflation' and 'discrepancy', got also {sorted(unknown)}"
            )
        return Calibration(float(spec.get("inflation", 1.0)), float(spec.get("discrepancy", 0.0)))
    if not isinstance(spec, str | Path):
        raise UserInputError(
            f"calibration must be None, 'auto', a file path or a dict, got {type(spec).__name__}"
        )
    ckpt = getattr(surrogate, "checkpoint_path", None)
    if spec == "auto":
        if ckpt is None:
            raise UserInputError(
                "calibration='auto' needs a surrogate loaded from a checkpoint (load_surrogate)"
            )
        path = calibration_path(ckpt)
        if not path.exists():
            raise UserInputError(
                f"no calibration for {ckpt} ({path} missing); fit one with `infotaxis-bench "
                "calibrate --model NAME --scenario NAME --checkpoint PATH`"
            )
    else:
        path = Path(spec)
        if not path.exists():
            raise UserInputError(f"calibration file {path} does not exist")
    st = path.stat()
    cal, fitted_for = _read(str(path), st.st_size, st.st_mtime_ns)
    if ckpt is not None and file_digest(ckpt) != fitted_for:
        raise UserInputError(
            f"{path} was fitted for checkpoint digest {fitted_for}, but the surrogate was loaded "
            f"from {ckpt} (digest {file_digest(ckpt)}); re-run `infotaxis-bench calibrate`"
        )
    return cal


@functools.lru_cache(maxsize=32)
def _read(path: str, size: int, mtime_ns: int):
    """`(calibration, checkpoint digest)` of a calibration file; cached by path, size and
    mtime, so a posterior called every study iteration does not re-read it."""
    try:
        rec = json.loads(Path(path).read_text())
        cal = Calibration(float(rec["inflation"]), float(rec["discrepancy"]))
        if rec.get("by_m"):
            t = rec["by_m"]
            cal = CalibrationTable(
                tuple(int(v) for v in t["m"]),
                tuple(float(v) for v in t["inflation"]),
                tuple(float(v) for v in t["discrepancy"]),
            )
        return cal, rec["checkpoint_digest"]
    except (ValueError, KeyError, TypeError) as e:
        raise UserInputError(f"{path} is not a calibration file ({e})") from None


def _inflated(pred, inflation: float):
    """Draws `pred (..., R, K)` scaled by `inflation` about their mean over R."""
    mean = pred.mean(axis=-2, keepdims=True)
    return mean + inflation * (pred - mean)


def mean_log_score(pred, d, sigma: float, inflation: float, discrepancy: float) -> float:
    """Mean log predictive density of readings `d (N, K)` under draws `pred (N, R, K)`
    calibrated with `(inflation, discrepancy)`."""
    s = math.sqrt(sigma**2 + discrepancy**2)
    return float(np.mean(mixture_log_density(_inflated(pred, inflation), d, s)))


def coverage(pred, d, sigma: float, inflation: float, discrepancy: float, level=0.9) -> float:
    """Fraction of readings inside the central `level` interval of the calibrated predictive."""
    s = math.sqrt(sigma**2 + discrepancy**2)
    return predictive_coverage(_inflated(pred, inflation), d, s, level)


def fit(pred: np.ndarray, d: np.ndarray, sigma: float) -> Calibration:
    """The `(inflation, discrepancy)` maximising `mean_log_score` (bounded L-BFGS-B over their
    logarithms, started from a coarse grid's best point)."""
    from scipy.optimize import minimize

    pred, d = np.asarray(pred, float), np.asarray(d, float)
    if pred.ndim != 3 or d.shape != (pred.shape[0], pred.shape[2]):
        raise ValueError(f"need pred (N, R, K) and d (N, K), got {pred.shape} and {d.shape}")
    (a_lo, a_hi), (t_lo, t_hi) = BOUNDS["inflation"], BOUNDS["discrepancy_over_sigma"]

    def loss(z):
        return -mean_log_score(pred, d, sigma, math.exp(z[0]), sigma * math.exp(z[1]))

    grid = [(math.log(a), math.log(t)) for a in (0.5, 1, 2, 4, 8) for t in (0.01, 0.3, 1, 3, 10)]
    z0 = min(grid, key=loss)
    bounds = [(math.log(a_lo), math.log(a_hi)), (math.log(t_lo), math.log(t_hi))]
    res = minimize(loss, z0, method="L-BFGS-B", bounds=bounds)
    z = res.x if res.fun <= loss(z0) else z0
    return Calibration(math.exp(z[0]), sigma * math.exp(z[1]))


def write_calibration(record: dict, path: str | Path) -> Path:
    """Write the record as JSON, atomically (usually to `calibration_path(checkpoint)`)."""
    path = Path(path)
    atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(record, indent=2) + "\n"))
    return path
