"""Tables of surrogate evaluations (`infotaxis-bench evaluate` files): W2 per model and
sensor count, ratios to the transformer, forward-model errors and posterior scores."""

from __future__ import annotations

import json

import numpy as np
import xarray as xr

from ..stats import BOOTSTRAP_DRAWS, BOOTSTRAP_SEED, mean_interval, ratio_interval
from .base import Entry, Table, fmt_interval


# ---- surrogate evaluations -----------------------------------------------------------------------
def _models(ds: xr.Dataset) -> list[str]:
    return [str(v) for v in np.atleast_1d(ds["model"].values)]


def _m_values(ds: xr.Dataset) -> list:
    return (
        [v.item() if hasattr(v, "item") else v for v in np.atleast_1d(ds["m"].values)]
        if "m" in ds.dims
        else [None]
    )


def _select(ds: xr.Dataset, var: str, model: int, m_index: int | None) -> np.ndarray:
    da = ds[var].isel(model=model)
    if m_index is not None and "m" in da.dims:
        da = da.isel(m=m_index)
    return np.ravel(da.values)


def surrogate_w2_table(entries: list[Entry]) -> Table:
    """Table-I style: W2^2 and W2 (mean, 95 % interval) per model at each sensor count m."""
    rows = []
    for e in entries:
        ds = e.ds
        for mi, m in enumerate(_m_values(ds)):
            for k, name in enumerate(_models(ds)):
                row = [] if len(entries) == 1 else [e.name]
                row += [name, "" if m is None else str(m)]
                for var in ("w2_sq", "w2"):
                    if var in ds:
                        v = _select(ds, var, k, None if m is None else mi)
                        mean, lo, hi, n = mean_interval(v, axis=0, nonnegative=True)
                        row.append(fmt_interval(mean, lo, hi))
                    else:
                        row.append("n/a")
                mm = None if m is None else mi
                row.append(str(int(np.sum(np.isfinite(_select(ds, "w2_sq", k, mm))))))
                if "converged" in ds:
                    c = _select(ds, "converged", k, mm).astype(float)
                    row.append(f"{100 * np.nanmean(c):.0f} %")
                else:
                    row.append("n/a")
                rows.append(row)
    cols = (["file"] if len(entries) > 1 else []) + [
        "model",
        "sensors m",
        "W2² [95 % CI]",
        "W2 [95 % CI]",
        "test instances",
        "Newton converged",
    ]
    return Table(
        title="Source reconstruction (paper Table I style)",
        columns=cols,
        rows=rows,
        note=(
            "Exact Wasserstein-2 between the predicted and the true source over held-out test "
            "instances; W2² is the squared distance (the paper's Table I unit is ambiguous, both "
            "are shown). Mean with a 95 % Student-t interval, lower end clipped at 0."
        ),
        key="table1",
    )


def _find_model(names: list[str], want: str) -> int | None:
    for i, n in enumerate(names):
        if n.lower() == want or n.lower().startswith(want):
            return i
    return None


def surrogate_ratio_table(entries: list[Entry]) -> Table | None:
    """Every model's ratio of mean W2² and of mean W2 to the transformer's, per m (paired
    bootstrap interval over the test instances); none without a transformer. The transformer
    is the model named by the dataset's `baseline` attribute when it has one (several
    transformers in one file), else the first whose name starts with "transformer". The
    Gaussian `exact` reference is left out (it is not a rival)."""
    rows = []
    for e in entries:
        ds = e.ds
        names = _models(ds)
        want = ds.attrs.get("baseline")
        t = names.index(want) if want in names else _find_model(names, "transformer")
        if t is None:
            continue
        others = [k for k, n in enumerate(names) if k != t and n != "exact"]
        for k in others:
            for mi, m in enumerate(_m_values(ds)):
                row = [] if len(entries) == 1 else [e.name]
                row += [f"{names[k]} / {names[t]}", "" if m is None else str(m)]
                for var in ("w2_sq", "w2"):
                    if var not in ds:
                        row.append("n/a")
                        continue
                    mm = None if m is None else mi
                    num, den = _select(ds, var, k, mm), _select(ds, var, t, mm)
                    row.append(fmt_interval(*ratio_interval(num, den)))
                rows.append(row)
    if not rows:
        return None
    cols = (["file"] if len(entries) > 1 else []) + [
        "models",
        "sensors m",
        "W2² ratio of means",
        "W2 ratio of means",
    ]
    return Table(
        title="Each model against the transformer",
        columns=cols,
        rows=rows,
        note=(
            "Ratio of mean errors over the same test instances; interval: percentile bootstrap "
            f"over instances ({BOOTSTRAP_DRAWS} draws, seed {BOOTSTRAP_SEED}). "
            "Below 1 favours the model over the transformer."
        ),
        key="ratio",
    )


def forward_error_table(entries: list[Entry]) -> Table | None:
    """Relative field errors: of G(f_hat) (the full pipeline) and of G(f_true) (forward model)."""
    if not any(v in e.ds for e in entries for v in ("field_error", "forward_error")):
        return None
    rows = []
    for e in entries:
        ds = e.ds
        for mi, m in enumerate(_m_values(ds)):
            for k, name in enumerate(_models(ds)):
                row = [] if len(entries) == 1 else [e.name]
                row += [name, "" if m is None else str(m)]
                for var in ("field_error", "forward_error"):
                    if var in ds:
                        v = _select(ds, var, k, None if m is None else mi)
                        row.append(fmt_interval(*mean_interval(v, axis=0, nonnegative=True)[:3]))
                    else:
                        row.append("n/a")
                rows.append(row)
    cols = (["file"] if len(entries) > 1 else []) + [
        "model",
        "sensors m",
        "field error of G(f̂) [95 % CI]",
        "forward error of G(f_true) [95 % CI]",
    ]
    return Table(
        title="Forward-model error",
        columns=cols,
        rows=rows,
        note=(
            "Relative error of the predicted field against the true field: with the predicted "
            "source G(f̂), and with the true source G(f_true) (the forward model alone; n/a for "
            "a model without one)."
        ),
        key="forward",
    )


def posterior_table(entries: list[Entry]) -> Table | None:
    """Posterior scores (`evaluate --draws`): W2 of draws and mean, spread, calibration, log
    score and 90 % coverage per model and m."""
    if not any("log_score" in e.ds for e in entries):
        return None
    rows = []
    for e in entries:
        ds = e.ds
        if "log_score" not in ds:
            continue
        names = json.loads(ds.attrs.get("posteriors", "{}") or "{}")
        for mi, m in enumerate(_m_values(ds)):
            for k, name in enumerate(_models(ds)):
                mm = None if m is None else mi
                if np.all(np.isnan(_select(ds, "post_w2_sq", k, mm))):
                    continue  # a model scored without draws (joined from another run)
                row = [] if len(entries) == 1 else [e.name]
                row += [f"{name} ({names.get(name, '?')})", "" if m is None else str(m)]
                for var in ("post_w2_sq", "post_mean_w2_sq", "spread_w2_sq"):
                    v = _select(ds, var, k, mm)
                    row.append(fmt_interval(*mean_interval(v, axis=0, nonnegative=True)[:3]))
                ratio = np.nanmean(_select(ds, "post_mean_w2_sq", k, mm)) / np.nanmean(
                    _select(ds, "spread_w2_sq", k, mm)
                )
                row.append(f"{ratio:.3g}")
                for var in ("log_score", "coverage90"):
                    row.append(fmt_interval(*mean_interval(_select(ds, var, k, mm), axis=0)[:3]))
                rows.append(row)
    cols = (["file"] if len(entries) > 1 else []) + [
        "model (posterior)",
        "sensors m",
        "E W2²(f_s, f) [95 % CI]",
        "W2²(mean, f)",
        "spread E W2²(f_s, mean)",
        "mean / spread",
        "log score (nats/reading)",
        "90 % coverage",
    ]
    old = [
        e.name for e in entries if "log_score" in e.ds and "coverage_estimator" not in e.ds.attrs
    ]
    caveat = (
        ""
        if not old
        else (
            " Coverage in these results" if len(entries) == 1 else f" Coverage in {', '.join(old)}"
        )
        + " (made before `coverage_estimator` was recorded) is the share inside the sample "
        "quantiles of the noisy draws, which a calibrated "
        "posterior with R draws fills only about (R - 1) 0.9 / (R + 1) of the time (0.85 for "
        "R = 32); newer results use the draws' Gaussian mixture (`metrics.predictive_coverage`)."
    )
    return Table(
        title="Posteriors",
        columns=cols,
        rows=rows,
        note=(
            "Posterior draws scored against the truth: W2² of each source draw and of the draws' "
            "mean to the true source, and the draws' own spread about their mean. For a "
            "calibrated posterior mean/spread is near 1 (much larger: over-confident). Log "
            "score and coverage are for held-out noisy readings at random points under the "
            "draws' Gaussian-mixture predictive (higher log score is better; coverage near "
            "0.90 when calibrated)." + caveat
        ),
        key="posterior",
    )
