"""Report figures (seaborn / matplotlib), drawn from stored results only.

Every function takes result datasets and returns a `matplotlib.figure.Figure` built without
pyplot (no global figure state, safe in worker processes); `png_bytes` renders one. Mesh plots
use the stored `x`, `y` node coordinates and `triangles`; the information gradient is the
recovered P1 gradient of the stored utility (cell gradients, area-averaged to nodes,
interpolated at the robots) computed with `geometry.Domain`.
"""

from __future__ import annotations

import io

import numpy as np
import pandas as pd
import seaborn as sns
import xarray as xr
from matplotlib.figure import Figure
from matplotlib.ticker import FormatStrFormatter, LogLocator, NullFormatter
from matplotlib.tri import Triangulation

from .tables import (
    Entry,
    arm_labels,
    centralised_arm,
    gossip_arms,
    mean_interval,
    team_interval,
    w2_summary,
)

DPI = 110
SOURCE_CMAP = "viridis"
UTILITY_CMAP = "magma"


def _fixed_colours() -> list[int]:
    """Colours that must survive palette reduction exactly (markers, lines, text), flat RGB."""
    cols = [(255, 0, 0), (255, 255, 255), (0, 0, 0)]
    cols += [tuple(int(round(255 * c)) for c in rgb) for rgb in sns.color_palette("colorblind", 8)]
    return [v for c in cols for v in c]


def png_bytes(fig: Figure) -> bytes:
    """The figure as PNG bytes with a 256-colour palette: median-cut colours of the image plus
    the exact marker/line colours, Floyd-Steinberg dithered (smooth colour maps, no banding).
    About 2.5x smaller than RGBA for mesh plots, which keeps `report.html` small enough to
    send. No timestamp metadata, so output is reproducible."""
    from PIL import Image

    buf = io.BytesIO()
    fig.savefig(
        buf,
        format="png",
        dpi=DPI,
        bbox_inches="tight",
        metadata={"Software": None},
        facecolor="white",
    )
    buf.seek(0)
    with Image.open(buf) as im:
        rgb = im.convert("RGB")
    fixed = _fixed_colours()
    free = 256 - len(fixed) // 3
    adaptive = rgb.quantize(colors=free, method=Image.Quantize.MEDIANCUT)
    palette = Image.new("P", (1, 1))
    palette.putpalette(fixed + adaptive.getpalette()[: 3 * free])  # exact colours win ties
    pal = rgb.quantize(palette=palette, dither=Image.Dither.FLOYDSTEINBERG)
    # PIL's palette lookup is approximate: pixels that are exactly a fixed colour get it
    src, idx = np.asarray(rgb), np.array(pal)
    for k, colour in enumerate(np.reshape(fixed, (-1, 3))):
        idx[np.all(src == colour, axis=-1)] = k
    pal = Image.fromarray(idx, mode="P")
    pal.putpalette(palette.getpalette())
    out = io.BytesIO()
    pal.save(out, format="PNG", optimize=True)
    return out.getvalue()


def _figure(
    nrows: int = 1, ncols: int = 1, size: tuple[float, float] = (5.5, 4.0), style="whitegrid"
):
    with sns.axes_style(style), sns.plotting_context("notebook", font_scale=0.9):
        fig = Figure(figsize=(size[0] * ncols, size[1] * nrows), layout="constrained")
        axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


# ---- mesh helpers --------------------------------------------------------------------------------
def points_of(ds: xr.Dataset) -> np.ndarray:
    return np.column_stack([ds["x"].values, ds["y"].values]).astype(float)


def triangulation(ds: xr.Dataset) -> Triangulation:
    p = points_of(ds)
    return Triangulation(p[:, 0], p[:, 1], np.asarray(ds["triangles"].values, dtype=np.int64))


def boundary_edges(triangles: np.ndarray) -> np.ndarray:
    """Edges `(e, 2)` that belong to exactly one triangle."""
    t = np.asarray(triangles, dtype=np.int64)
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(e, axis=0, return_counts=True)
    return uniq[count == 1]


def domain_of(ds: xr.Dataset):
    """A `geometry.Domain` rebuilt from the stored points and triangles."""
    from ..geometry import Domain, MeshData

    tris = np.asarray(ds["triangles"].values, dtype=np.int64)
    mesh = MeshData(points_of(ds), tris, {"boundary": boundary_edges(tris)}, {"kind": "stored"})
    return Domain(mesh)


def utility_gradient(domain, utility: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Information gradient `(k, 2)` of a nodal utility `(n,)` at points `xy (k, 2)`.

    P1 cell gradients averaged to the nodes (area weights), then interpolated at the points;
    points a hair outside the mesh are first moved onto it.
    """
    g = domain.nodal_gradient(np.nan_to_num(np.asarray(utility, dtype=float)))  # (n, 2)
    x = domain.project_inside(np.asarray(xy, dtype=float))
    return np.stack([domain.interpolate(g[:, 0], x), domain.interpolate(g[:, 1], x)], axis=-1)


def _outline(ax, ds: xr.Dataset, color="black") -> None:
    p = points_of(ds)
    for a, b in boundary_edges(ds["triangles"].values):
        ax.plot(p[[a, b], 0], p[[a, b], 1], color=color, lw=1.0, solid_capstyle="round")


def _frame(ax, ds: xr.Dataset) -> None:
    p = points_of(ds)
    pad = 0.03 * float(np.max(np.ptp(p, axis=0)))
    ax.set_xlim(p[:, 0].min() - pad, p[:, 0].max() + pad)
    ax.set_ylim(p[:, 1].min() - pad, p[:, 1].max() + pad)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.grid(False)


def _true_sources(ds: xr.Dataset, trial: int) -> np.ndarray:
    if "source_xy" not in ds:
        return np.zeros((0, 2))
    xy = ds["source_xy"].isel(trial=trial).transpose("source", "xy").values
    return xy[np.all(np.isfinite(xy), axis=1)]


def _positions(ds: xr.Dataset, arm: int, trial: int) -> np.ndarray:
    """`(iteration, robot, 2)` positions of one run."""
    return ds["position"].isel(arm=arm, trial=trial).transpose("iteration", "robot", "xy").values


def _field_contours(ax, tri, ds: xr.Dataset, trial: int, color: str) -> None:
    if "true_field" not in ds:
        return
    u = ds["true_field"].isel(trial=trial).values
    if np.all(np.isfinite(u)) and np.ptp(u) > 0:
        ax.tricontour(tri, u, levels=8, colors=color, linewidths=0.8, alpha=0.85)


def pick_trial(ds: xr.Dataset) -> int:
    """A representative trial: median final error of the best arm (by mean final error)."""
    final = ds["w2"].isel(iteration=-1).transpose("arm", "trial").values
    with np.errstate(all="ignore"):
        means = np.nanmean(final, axis=1)
    if not np.any(np.isfinite(means)):
        return 0
    best = final[int(np.nanargmin(means))]
    ok = np.flatnonzero(np.isfinite(best))
    order = ok[np.argsort(best[ok])]
    return int(order[(len(order) - 1) // 2])


# ---- error vs iteration --------------------------------------------------------------------------
def _palette(labels: list[str]) -> dict[str, tuple]:
    uniq = list(dict.fromkeys(labels))
    return dict(zip(uniq, sns.color_palette("colorblind", len(uniq)), strict=False))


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
    fig, axes = _figure(1, 2 if paired else 1, size=(5.4, 4.2))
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
    if paired:
        ax.get_legend().remove()
        _paired_panel(axes[0, 1], entries[0], pal)
    else:
        sns.move_legend(ax, "upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
    fig.suptitle("Source error per iteration", fontsize=11)
    return fig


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
def _draw_trajectories(ax, pos: np.ndarray, color="black") -> None:
    """Robot paths `(iteration, robot, 2)` as lines with start (circle) and end (square) marks."""
    for r in range(pos.shape[1]):
        p = pos[:, r]
        p = p[np.all(np.isfinite(p), axis=1)]
        if len(p) == 0:
            continue
        ax.plot(p[:, 0], p[:, 1], color=color, lw=0.9, alpha=0.75, zorder=3)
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
            _draw_trajectories(ax, _positions(ds, a, trial))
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
        "at 0), true field (white contours), robot paths (black)",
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


# ---- distributed runs ----------------------------------------------------------------------------
def gossip_errors(entry: Entry) -> Figure:
    """Per-robot W2 (mean over trials) of each gossip arm against the centralised arm's W2."""
    ds = entry.ds
    arms = gossip_arms(ds)
    labels = arm_labels(ds)
    fig, axes = _figure(1, len(arms), size=(5.6, 4.0))
    its = ds["iteration"].values.astype(int)
    for ax, a in zip(axes.ravel(), arms, strict=False):
        w = ds["w2_robot"].isel(arm=a).transpose("iteration", "trial", "robot").values
        with np.errstate(all="ignore"):
            per_robot = np.nanmean(w, axis=1)
        colors = sns.color_palette("crest", w.shape[2])
        for r in range(w.shape[2]):
            ax.plot(
                its,
                per_robot[:, r],
                color=colors[r],
                lw=0.9,
                alpha=0.8,
                label="each robot" if r == 0 else None,
            )
        m, lo, hi, _ = team_interval(w)
        ax.plot(its, m, color="tab:blue", lw=2.2, label=f"{labels[a]} (mean over robots)")
        ax.fill_between(its, lo, hi, color="tab:blue", alpha=0.15, lw=0)
        c = centralised_arm(ds, a)
        if c is not None:
            cm, clo, chi, _ = w2_summary(ds, c)
            name = labels[c] if "central" in labels[c] else f"{labels[c]} (centralised)"
            ax.plot(its, cm, color="black", lw=2.2, ls="--", label=name)
            ax.fill_between(its, clo, chi, color="black", alpha=0.12, lw=0)
        ax.set_xlabel("iteration")
        ax.set_ylabel("W2 of each robot's estimate")
        ax.set_xticks(its)
        ax.set_title(f"{labels[a]}: per-robot error vs centralised", fontsize=10)
        ax.legend(fontsize=8)
    return fig


def knowledge_vs_lag(entry: Entry) -> Figure:
    """Fraction of each past iteration's measurements that reached each robot by the end."""
    ds = entry.ds
    arms = gossip_arms(ds)
    labels = arm_labels(ds)
    lags = ds["lag"].values.astype(int)
    fig, axes = _figure(size=(5.6, 4.0))
    ax = axes[0, 0]
    pal = sns.color_palette("colorblind", len(arms))
    for col, a in zip(pal, arms, strict=True):
        k = ds["knowledge"].isel(arm=a).transpose("lag", "trial", "robot").values
        with np.errstate(all="ignore"):
            per_robot = np.nanmean(k, axis=1)
        for r in range(k.shape[2]):
            ax.plot(-lags, per_robot[:, r], color=col, lw=0.7, alpha=0.35)
        m, lo, hi, _ = team_interval(k)
        lo, hi = np.clip(lo, 0.0, 1.0), np.clip(hi, 0.0, 1.0)
        ax.plot(-lags, m, color=col, lw=2.2, marker="o", label=f"{labels[a]} (mean; thin: robots)")
        ax.fill_between(-lags, lo, hi, color=col, alpha=0.15, lw=0)
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("measurement iteration relative to the final one (-lag)")
    ax.set_ylabel("fraction of those measurements known")
    ax.set_xticks(-lags)
    ax.set_title("Information spread through the team at the final iteration", fontsize=10)
    ax.legend(fontsize=8)
    return fig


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
