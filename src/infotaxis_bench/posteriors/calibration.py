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
for other weights is refused.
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


def coverage(pred, d, sigma: float, inflation: float, discrepancy: float, rng, level=0.9) -> float:
    """Fraction of readings inside the central `level` interval of the calibrated predictive."""
    s = math.sqrt(sigma**2 + discrepancy**2)
    return predictive_coverage(_inflated(pred, inflation), d, s, rng, level)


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


def heldout_predictive(
    posterior,
    surrogate,
    scenario,
    n_val: int,
    m_values,
    seed: int,
    draws: tuple[int, int],
    n_heldout: int,
    h: float | None = None,
    progress: bool = False,
):
    """Draws at held-out points for `n_val` instances of `seed` and each sensor count, seeded
    as `evaluate` seeds its sets: `{m: (pred (n_val, S*T, K), d (n_val, K))}`."""
    from tqdm.auto import tqdm

    from ..data import generate
    from ..evaluation import heldout_set, sensor_set
    from ..training.sampler import ObservationSampler

    dom = scenario.domain
    U = generate(scenario.name, n_val, seed, 1, False, **({} if h is None else {"h": h}))[
        "u"
    ].values
    sampler = ObservationSampler(dom, sigma=scenario.sigma)
    out = {}
    bar = tqdm(total=n_val * len(m_values), desc="calibration draws", disable=not progress)
    for m in m_values:
        P, D = [], []
        for i in range(n_val):
            obs = sensor_set(sampler, U[i], m, (seed, i, m))
            cells, bary, noise = heldout_set(sampler, (seed, i, m, 1), n_heldout)
            tri = dom.triangles[cells]
            D.append(np.einsum("kv,kv->k", bary, U[i][tri]) + scenario.sigma * noise)
            rng = np.random.default_rng([seed, i, m, 2])
            ps = posterior.sample(surrogate, obs, draws[0], draws[1], rng)
            fld = ps.field.reshape(-1, ps.field.shape[-1])
            P.append(np.einsum("kv,skv->sk", bary, fld[:, tri]))
            bar.update(1)
        out[m] = (np.array(P), np.array(D))
    bar.close()
    return out


def calibrate(
    model: str,
    scenario: str,
    checkpoint: str | None = None,
    n_val: int = 50,
    m_values=(5, 10, 20, 50, 100),
    seed: int = VALIDATION_SEED,
    draws: tuple[int, int] = (8, 4),
    n_heldout: int = 50,
    masks: str = "shared",
    h: float | None = None,
    progress: bool = True,
) -> dict:
    """Fit the MC-dropout calibration of a learned surrogate on validation instances; returns
    the record `write_calibration` stores (factors, digest, settings, per-m scores)."""
    import time

    from .. import __version__
    from ..models import load_surrogate
    from ..scenarios import get_scenario
    from .mc_dropout import MCDropoutPosterior

    if n_val < 1 or n_heldout < 1 or min(draws) < 1 or not m_values:
        raise UserInputError(
            f"need n_val, n_heldout >= 1, draws (S, T) >= 1 and sensor counts; got {n_val}, "
            f"{n_heldout}, {draws}, {m_values}"
        )
    t0 = time.perf_counter()
    sc = get_scenario(scenario, **({} if h is None else {"h": h}))
    sur = load_surrogate(model, sc, **({} if checkpoint is None else {"checkpoint": checkpoint}))
    post = MCDropoutPosterior(masks=masks)
    per_m = heldout_predictive(post, sur, sc, n_val, m_values, seed, draws, n_heldout, h, progress)
    pred = np.concatenate([p for p, _ in per_m.values()])
    d = np.concatenate([q for _, q in per_m.values()])
    cal = fit(pred, d, sc.sigma)
    table = {m: fit(p, q, sc.sigma) for m, (p, q) in per_m.items()}
    scores = {}
    for m, (p, q) in per_m.items():
        rng = np.random.default_rng(0)
        row = {}
        for key, c in (("raw", Calibration()), ("pooled", cal), ("by_m", table[m])):
            row[f"log_score_{key}"] = mean_log_score(p, q, sc.sigma, c.inflation, c.discrepancy)
            row[f"coverage90_{key}"] = coverage(p, q, sc.sigma, c.inflation, c.discrepancy, rng)
        scores[str(m)] = row
    ms = sorted(table)
    return {
        "model": model,
        "scenario": scenario,
        "checkpoint": sur.checkpoint_path.name,  # the weights are identified by the digest
        "checkpoint_digest": file_digest(sur.checkpoint_path),
        "posterior": "mc_dropout",
        "masks": masks,
        "inflation": cal.inflation,  # pooled over the sensor counts
        "discrepancy": cal.discrepancy,
        "by_m": {
            "m": ms,
            "inflation": [table[m].inflation for m in ms],
            "discrepancy": [table[m].discrepancy for m in ms],
        },
        "sigma": sc.sigma,
        "validation": {
            "seed": seed,
            "n_instances": n_val,
            "m": list(m_values),
            "draws": list(draws),
            "n_heldout": n_heldout,
        },
        "scores": scores,
        "package_version": __version__,
        "seconds": round(time.perf_counter() - t0, 1),
    }


def write_calibration(record: dict, path: str | Path) -> Path:
    """Write the record as JSON, atomically (usually to `calibration_path(checkpoint)`)."""
    path = Path(path)
    atomic_write(path, lambda tmp: Path(tmp).write_text(json.dumps(record, indent=2) + "\n"))
    return path
