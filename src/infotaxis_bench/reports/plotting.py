"""What every report figure builds on: figure creation, PNG rendering and the mesh helpers.
The figures themselves live by study type in `figures_active.py`, `figures_gossip.py` and
`figures_surrogate.py`; `figures.py` gathers them.

Figures are built without pyplot (`_figure`: no global figure state, safe in worker
processes); `png_bytes` renders one. Mesh plots use the stored `x`, `y` node coordinates and `triangles`; the information gradient is the
recovered P1 gradient of the stored utility (cell gradients, area-averaged to nodes,
interpolated at the robots) computed with `geometry.Domain`.
"""

from __future__ import annotations

import io

import numpy as np
import seaborn as sns
import xarray as xr
from matplotlib.figure import Figure
from matplotlib.tri import Triangulation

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


def _palette(labels: list[str]) -> dict[str, tuple]:
    uniq = list(dict.fromkeys(labels))
    return dict(zip(uniq, sns.color_palette("colorblind", len(uniq)), strict=False))
