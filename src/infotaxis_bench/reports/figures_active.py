"""Figures of active-sensing studies: W2 per iteration (with W2 against the team's distance
driven and the paired panel), the trial map (true source, each arm's final estimate, the paths
driven) and the utility map with its gradient."""

from __future__ import annotations

import numpy as np
import pandas as pd
import seaborn as sns
import xarray as xr
from matplotlib.figure import Figure

from ..stats import mean_interval
from .active import has_travel, team_distance, w2_summary
from .base import Entry, arm_labels
from .plotting import (
    SOURCE_CMAP,
    UTILITY_CMAP,
    _field_contours,
    _figure,
    _frame,
    _outline,
    _palette,
    _positions,
    _true_sources,
    domain_of,
    points_of,
    triangulation,
    utility_gradient,
)

# ---- error vs iteration --------------------------------------------------------------------------


def error_curves(entries: list[Entry], log: bool | None = None) -> Figure:
    """Mean W2 vs iteration per arm with 95 % t bands; several files are overlaid (line style
    per file, colour per arm label). For one file with several arms a second panel shows each
    arm's W2 minus the best arm's, paired trial by trial (the arms of a trial share its
    instance and start, so this removes the trial-to-trial spread the first panel's bands
    carry)."""
    rows, bands = [], []
    for e in entries:
        for a, lab in enumerate(arm_labels(e.ds)):
            m, lo, hi, _ = w2_summary(e.ds, a)
            its = e.ds["iteration"].values.astype(int)
            rows += [
                {"iteration": i, "W2": v, "arm": lab, "file": e.name}
                for i, v in zip(its, m, strict=True)
            ]
            bands.append((lab, e.name, its, lo, hi))
    df = pd.DataFrame(rows)
    pal = _palette(list(df["arm"]))
    multi = len(entries) > 1
    paired = not multi and entries[0].ds.sizes["arm"] > 1
    travel = any(has_travel(e.ds) for e in entries)
    fig, axes = _figure(1, 1 + int(travel) + int(paired), size=(5.4, 4.2))
    ax = axes[0, 0]
    sns.lineplot(
        data=df,
        x="iteration",
        y="W2",
        hue="arm",
        style="file" if multi else None,
        palette=pal,
        markers=True,
        marker=None if multi else "o",
        dashes=True,
        ax=ax,
        errorbar=None,
    )
    for lab, _, its, lo, hi in bands:
        if np.any(np.isfinite(lo)):
            ax.fill_between(its, lo, hi, color=pal[lab], alpha=0.18, lw=0)
    finite = df["W2"].to_numpy(dtype=float)
    finite = finite[np.isfinite(finite) & (finite > 0)]
    if log is None:
        log = len(finite) > 0 and finite.max() / finite.min() > 20
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("iteration (0 = after the initial measurements)")
    ax.set_ylabel("W2(source estimate, true source)")
    ax.set_xticks(sorted(df["iteration"].unique()))
    ntr = "/".join(str(e.ds.sizes["trial"]) for e in entries)
    ax.set_title(f"Mean over {ntr} trials, 95 % band", fontsize=10)
    if travel:
        _distance_panel(axes[0, 1], entries, pal, log)
    if paired:
        ax.get_legend().remove()
        _paired_panel(axes[0, 1 + int(travel)], entries[0], pal)
    else:
        sns.move_legend(ax, "upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.suptitle(
        "Source error per iteration" + (" and per distance driven" if travel else ""), fontsize=11
    )
    return fig


def _distance_panel(ax, entries: list[Entry], pal: dict, log: bool) -> None:
    """Mean W2 against the mean cumulative team distance, one line per arm (markers at the
    iterations; files without travel are left out)."""
    styles = ["-", "--", ":", "-."]
    for j, e in enumerate(entries):
        if not has_travel(e.ds):
            continue
        for a, lab in enumerate(arm_labels(e.ds)):
            m = w2_summary(e.ds, a)[0]
            with np.errstate(all="ignore"):
                dist = np.nanmean(team_distance(e.ds, a), axis=0)
            ax.plot(dist, m, marker="o", ms=3, color=pal[lab], ls=styles[j % 4], label=lab)
    if log:
        ax.set_yscale("log")
    ax.set_xlabel("team distance driven (sum over robots, domain units)")
    ax.set_ylabel("W2(source estimate, true source)")
    ax.set_title("Mean W2 against mean team distance", fontsize=10)


def _paired_panel(ax, entry: Entry, pal: dict) -> None:
    ds = entry.ds
    labels = arm_labels(ds)
    w = ds["w2"].transpose("arm", "iteration", "trial").values
    with np.errstate(all="ignore"):
        best = int(np.nanargmin(np.nanmean(w[:, -1], axis=1)))
    its = ds["iteration"].values.astype(int)
    ax.axhline(0.0, color=pal[labels[best]], lw=1.6, label=f"{labels[best]} (best, reference)")
    for a, lab in enumerate(labels):
        if a == best:
            continue
        m, lo, hi, _ = mean_interval(w[a] - w[best], axis=1)
        ax.plot(its, m, marker="o", color=pal[lab], label=lab)
        ax.fill_between(its, lo, hi, color=pal[lab], alpha=0.18, lw=0)
    ax.set_xticks(its)
    ax.set_xlabel("iteration (0 = after the initial measurements)")
    ax.set_ylabel(f"W2 minus {labels[best]}'s W2, same trial")
    ax.set_title("Paired difference to the best arm, 95 % band", fontsize=10)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False, title="arm")


# ---- one trial on the mesh -----------------------------------------------------------------------
def driven_paths(ds: xr.Dataset, arm: int, trial: int) -> list[np.ndarray] | None:
    """Each robot's whole route `(P, 2)` over the trial, its stored paths joined (None for a
    file without paths)."""
    if "path" not in ds:
        return None
    paths = ds["path"].isel(arm=arm, trial=trial).transpose("iteration", "robot", "point", "xy")
    paths = paths.values
    out = []
    for r in range(paths.shape[1]):
        legs = [q[np.all(np.isfinite(q), axis=1)] for q in paths[:, r]]
        legs = [q for q in legs if len(q)]
        out.append(np.vstack(legs) if legs else np.zeros((0, 2)))
    return out


def _draw_trajectories(ax, pos: np.ndarray, color="black", routes=None) -> None:
    """Robot positions `(iteration, robot, 2)` (dots where they measured) joined by the paths
    they drove (`routes`, one polyline per robot; straight lines without them), with start
    (circle) and end (square) marks."""
    for r in range(pos.shape[1]):
        p = pos[:, r]
        p = p[np.all(np.isfinite(p), axis=1)]
        if len(p) == 0:
            continue
        line = p if routes is None or len(routes[r]) == 0 else routes[r]
        ax.plot(line[:, 0], line[:, 1], color=color, lw=0.9, alpha=0.75, zorder=3)
        ax.scatter(p[:, 0], p[:, 1], s=6, color=color, zorder=3)
        ax.scatter(
            p[0, 0],
            p[0, 1],
            s=40,
            facecolor="white",
            edgecolor=color,
            lw=1.2,
            zorder=4,
            marker="o",
            label="start" if r == 0 else None,
        )
        ax.scatter(
            p[-1, 0],
            p[-1, 1],
            s=40,
            color=color,
            zorder=4,
            marker="s",
            label="end" if r == 0 else None,
        )


def trial_map(entry: Entry, trial: int, arms: list[int] | None = None) -> Figure:
    """One trial on the mesh: a first panel with the true source, then one panel per arm with
    its final predicted source (colour, clipped at 0 as scored, one colour scale for all
    panels), the true field (contours), robot paths and the true source centres."""
    ds = entry.ds
    labels = arm_labels(ds)
    arms = list(range(ds.sizes["arm"])) if arms is None else arms
    panels = [None, *arms]  # None: the truth
    ncols = min(4, len(panels))
    nrows = int(np.ceil(len(panels) / ncols))
    fig, axes = _figure(nrows, ncols, size=(3.9, 3.9), style="white")
    tri = triangulation(ds)
    centres = _true_sources(ds, trial)
    final = ds["w2"].isel(trial=trial, iteration=-1).values
    fields = {
        a: np.clip(np.nan_to_num(ds["source_estimate"].isel(arm=a, trial=trial).values), 0, None)
        for a in arms
    }
    truth = (
        np.nan_to_num(ds["true_source"].isel(trial=trial).values) if "true_source" in ds else None
    )
    # one scale, set by the estimates (a peaked truth saturates rather than washing them out)
    vmax = max([float(f.max()) for f in fields.values()] + [0.0])
    if vmax <= 0:
        vmax = float(truth.max()) if truth is not None and truth.max() > 0 else 1.0
    extend = "max" if truth is not None and truth.max() > vmax * 1.001 else "neither"
    pc = None
    for k, ax in enumerate(axes.ravel()):
        if k >= len(panels):
            ax.set_visible(False)
            continue
        a = panels[k]
        f = truth if a is None else fields[a]
        if f is not None:
            pc = ax.tripcolor(tri, f, shading="gouraud", cmap=SOURCE_CMAP, vmin=0.0, vmax=vmax)
        _field_contours(ax, tri, ds, trial, "white")
        _outline(ax, ds)
        if a is not None:
            _draw_trajectories(ax, _positions(ds, a, trial), routes=driven_paths(ds, a, trial))
        if len(centres):
            ax.scatter(
                centres[:, 0],
                centres[:, 1],
                marker="X",
                s=80,
                color="red",
                edgecolor="white",
                lw=0.8,
                zorder=5,
                label="true source centre",
            )
        _frame(ax, ds)
        if a is None:
            ax.set_title("truth: source and field", fontsize=10)
        else:
            ax.set_title(f"{labels[a]}: final W2 {final[a]:.3g}", fontsize=10)
        if k == 1:
            ax.legend(loc="lower left", fontsize=7, framealpha=0.8)
    if pc is not None:
        fig.colorbar(
            pc, ax=axes.ravel().tolist(), shrink=0.7, label="source density", extend=extend
        )
    fig.suptitle(
        f"Trial {int(ds['trial'].values[trial])}: source (colour; arms: final estimate clipped "
        "at 0), true field (white contours), robot paths (black)"
        + (", as driven inside the domain" if "path" in ds else ""),
        fontsize=10,
    )
    return fig


def utility_arm(ds: xr.Dataset) -> int | None:
    """The arm whose stored utility is shown: BALD if present, else the first arm with a
    non-constant utility (a random acquisition has none)."""
    if "utility" not in ds:
        return None
    u = ds["utility"].transpose("arm", ...).values
    ok = [a for a in range(ds.sizes["arm"]) if np.any(np.isfinite(u[a])) and np.nanstd(u[a]) > 0]
    if not ok:
        return None
    if "acquisition" in ds.coords or "acquisition" in ds:
        acq = [str(v).lower() for v in ds["acquisition"].values]
        for a in ok:
            if acq[a] == "bald":
                return a
    return ok[0]


def utility_positions(ds: xr.Dataset, arm: int, trial: int) -> np.ndarray:
    """Robot positions `(robot, 2)` where the stored utility was computed.

    The stored utility is the last one computed: from the posterior after iteration K - 1, the
    one that drove the move to the final positions; so the robots stood at iteration K - 1.
    A `iteration` attribute on the variable, if present, names another iteration.
    """
    pos = _positions(ds, arm, trial)
    it = ds["utility"].attrs.get("iteration")
    if it is None:
        j = max(0, pos.shape[0] - 2)
    else:
        its = [int(v) for v in ds["iteration"].values]
        j = its.index(int(it)) if int(it) in its else pos.shape[0] - 1
    return pos[j]


def utility_map(entry: Entry, trial: int, arm: int, domain=None) -> Figure:
    """Stored utility over the domain, true field contours, robots and information-gradient
    arrows at the robots (paper figure 'evaluation of U')."""
    ds = entry.ds
    domain = domain_of(ds) if domain is None else domain
    u = ds["utility"].isel(arm=arm, trial=trial).values
    xy = utility_positions(ds, arm, trial)
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    fig, axes = _figure(size=(6.0, 5.2), style="white")
    ax = axes[0, 0]
    tri = triangulation(ds)
    pc = ax.tripcolor(tri, np.nan_to_num(u), shading="gouraud", cmap=UTILITY_CMAP)
    acq = str(ds["acquisition"].values[arm]) if "acquisition" in ds.coords else "utility"
    extent = np.ptp(points_of(ds), axis=0)
    shrink = float(np.clip(0.85 * extent[1] / extent[0], 0.45, 0.85))  # about the domain's height
    fig.colorbar(pc, ax=ax, shrink=shrink, label=f"{acq} utility U(x)")
    _field_contours(ax, tri, ds, trial, "white")
    _outline(ax, ds)
    if len(xy):
        g = utility_gradient(domain, u, xy)
        norm = np.linalg.norm(g, axis=1)
        d = np.where(norm[:, None] > 0, g / np.maximum(norm, 1e-300)[:, None], 0.0)
        length = 0.12 * float(np.max(np.ptp(points_of(ds), axis=0)))
        ax.quiver(
            xy[:, 0],
            xy[:, 1],
            d[:, 0] * length,
            d[:, 1] * length,
            color="red",
            angles="xy",
            scale_units="xy",
            scale=1.0,
            width=0.008,
            zorder=5,
            label="information gradient",
        )
        ax.scatter(
            xy[:, 0],
            xy[:, 1],
            s=45,
            facecolor="white",
            edgecolor="red",
            lw=1.5,
            zorder=6,
            label="robots",
        )
        ax.legend(loc="lower left", fontsize=8, framealpha=0.8)
    _frame(ax, ds)
    labels = arm_labels(ds)
    ax.set_title(
        f"{labels[arm]}, trial {int(ds['trial'].values[trial])}: utility (colour), true field "
        "(contours),\ninformation-gradient direction at the robots (red)",
        fontsize=9,
    )
    return fig
