"""Figures of surrogate evaluations: W2 histograms per model and W2 against the number of
readings."""

from __future__ import annotations

import numpy as np
import pandas as pd
import seaborn as sns
from matplotlib.figure import Figure
from matplotlib.ticker import FormatStrFormatter, LogLocator, NullFormatter

from ..stats import mean_interval
from .base import Entry
from .plotting import (
    _figure,
    _palette,
)


# ---- surrogate evaluations -----------------------------------------------------------------------
def _surrogate_frame(entries: list[Entry], var: str) -> pd.DataFrame:
    rows = []
    for e in entries:
        ds = e.ds
        if var not in ds:
            continue
        da = ds[var]
        if "m" not in da.dims:
            da = da.expand_dims(m=[0])
        da = da.transpose("model", "m", ...)
        vals = da.values.reshape(da.sizes["model"], da.sizes["m"], -1)
        for i, model in enumerate(da["model"].values):
            name = str(model) if len(entries) == 1 else f"{e.name}: {model}"
            for j, m in enumerate(da["m"].values):
                v = vals[i, j]
                v = v[np.isfinite(v)]
                rows += [{"model": name, "m": int(m), var: float(x)} for x in v]
    return pd.DataFrame(rows)


def surrogate_histograms(entries: list[Entry], var: str = "w2") -> Figure:
    """Histogram of per-instance errors per model, one panel per sensor count m (at most 4)."""
    df = _surrogate_frame(entries, var)
    ms = sorted(df["m"].unique()) if len(df) else [0]
    if len(ms) > 4:
        ms = [ms[int(round(i))] for i in np.linspace(0, len(ms) - 1, 4)]
    fig, axes = _figure(1, len(ms), size=(4.4, 3.6))
    positive = len(df) > 0 and bool(np.all(df[var] > 0))
    if len(df):  # one set of bin edges for every panel and model, so panels compare
        lo, hi = float(df[var].min()), float(df[var].max())
        edges = np.geomspace(lo, hi * (1 + 1e-9), 16) if positive and hi > lo else 15
    for ax, m in zip(axes.ravel(), ms, strict=False):
        sub = df[df["m"] == m]
        if len(sub):
            sns.histplot(
                data=sub,
                x=var,
                hue="model",
                element="step",
                stat="density",
                common_norm=False,
                log_scale=positive,
                ax=ax,
                bins=np.log10(edges) if positive and not np.isscalar(edges) else edges,
            )
            if positive:
                ax.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
                ax.xaxis.set_major_formatter(FormatStrFormatter("%g"))
                ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_title(f"m = {m} sensors", fontsize=10)
        ax.set_xlabel({"w2": "W2", "w2_sq": "W2²"}.get(var, var) + " per test instance")
    fig.suptitle("Source-error distribution over test instances", fontsize=10)
    return fig


def surrogate_error_vs_m(entries: list[Entry], var: str = "w2") -> Figure | None:
    """Mean error per model against the number of sensors m, with 95 % t bands."""
    df = _surrogate_frame(entries, var)
    if len(df) == 0 or df["m"].nunique() < 2:
        return None
    fig, axes = _figure(size=(5.6, 4.0))
    ax = axes[0, 0]
    pal = _palette(list(df["model"]))
    for model, sub in df.groupby("model", sort=False):
        ms = sorted(sub["m"].unique())
        stats_ = [
            mean_interval(sub[sub["m"] == m][var].to_numpy(), axis=0, nonnegative=True) for m in ms
        ]
        mean = np.array([s[0] for s in stats_])
        ax.plot(ms, mean, marker="o", color=pal[model], label=model)
        ax.fill_between(
            ms, [s[1] for s in stats_], [s[2] for s in stats_], color=pal[model], alpha=0.18, lw=0
        )
    ax.set_yscale("log")
    ax.set_xlabel("number of sensors m")
    ax.set_ylabel({"w2": "W2", "w2_sq": "W2²"}.get(var, var))
    ax.set_title("Source error against the number of sensors (mean, 95 % band)", fontsize=10)
    ax.legend(fontsize=8)
    return fig
