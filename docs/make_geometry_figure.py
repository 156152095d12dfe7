"""Draw `docs/hallway.png`: the hallway mesh with its inlets and outlets, and one sample flow.

Usage: `python docs/make_geometry_figure.py [--h 0.11] [--out docs/hallway.png]`.
Left: the default advection-diffusion mesh, walls black, inlets red, outlets yellow, labelled
with their boundary-group names. Right: the Stokes flow (unit mean speed) with outlets 1, 3
and 4 open, speed in colour and streamlines.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

from infotaxis_bench.geometry.mesh import HALLWAY_INLETS, HALLWAY_OUTLETS  # noqa: E402
from infotaxis_bench.scenarios import get_scenario  # noqa: E402

OPEN = ("outlet_1", "outlet_3", "outlet_4")
RED, YELLOW = "#d62728", "#f2c200"
# label offsets (outwards from each opening), in length units
_OFFSET = {
    "inlet_0": (0, -0.28),
    "inlet_1": (-0.1, 0),
    "outlet_0": (0, -0.28),
    "outlet_1": (0.1, 0),
    "outlet_2": (0.1, 0),
    "outlet_3": (0, 0.25),
    "outlet_4": (0, 0.25),
    "outlet_5": (-0.1, 0),
}


def _segments(points, edges):
    return points[edges]


def _draw_boundary(ax, domain, open_only=None, labels=True):
    p = domain.points
    ax.add_collection(LineCollection(_segments(p, domain.edge_groups["wall"]), colors="k", lw=1.2))
    for name in (*HALLWAY_INLETS, *HALLWAY_OUTLETS):
        inlet = name.startswith("inlet")
        is_open = inlet or open_only is None or name in open_only
        color = RED if inlet else (YELLOW if is_open else "0.55")
        ax.add_collection(
            LineCollection(
                _segments(p, domain.edge_groups[name]),
                colors=color,
                lw=5,
                linestyles="solid" if is_open else (0, (2, 1)),
                zorder=3,
            )
        )
        if labels:
            c = p[np.unique(domain.edge_groups[name])].mean(axis=0) + np.array(_OFFSET[name])
            dx, dy = _OFFSET[name]
            ha = "right" if dx < 0 else "left" if dx > 0 else "center"
            va = "top" if dy < 0 else "bottom" if dy > 0 else "center"
            text = (
                name
                if open_only is None or inlet
                else f"{name} ({'open' if is_open else 'closed'})"
            )
            ax.text(*c, text, ha=ha, va=va, fontsize=8, color="k", zorder=4)


def main(argv=None) -> Path:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--h", type=float, default=None, help="mesh size (default: the scenario's)")
    ap.add_argument("--out", default=str(Path(__file__).with_name("hallway.png")))
    args = ap.parse_args(argv)

    sc = get_scenario("hallway", h=args.h)
    domain = sc.domain
    mask = np.array([name in OPEN for name in HALLWAY_OUTLETS])
    v = sc.velocity(mask)
    p, t = domain.points, domain.triangles

    fig, axes = plt.subplots(1, 2, figsize=(14, 5.4), constrained_layout=True)
    ax = axes[0]
    ax.triplot(p[:, 0], p[:, 1], t, color="0.75", lw=0.4)
    _draw_boundary(ax, domain)
    ax.set_title(
        f"hallway mesh: {domain.n} nodes, {len(t)} triangles (h = {domain.mesh.params['h']})"
        "\ninlets red, outlets yellow"
    )

    ax = axes[1]
    speed = np.linalg.norm(v, axis=1)
    tpc = ax.tripcolor(p[:, 0], p[:, 1], t, speed, shading="gouraud", cmap="viridis")
    fig.colorbar(tpc, ax=ax, shrink=0.8, label="|v| (mean over Omega = 1)")
    gx, gy = np.meshgrid(np.linspace(0, 6, 241), np.linspace(0, 4, 161))
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    inside = domain.contains(xy)
    grid = np.full((len(xy), 2), np.nan)
    grid[inside] = domain.interpolate(v.T, xy[inside]).T
    u = np.ma.masked_invalid(grid[:, 0].reshape(gx.shape))
    w = np.ma.masked_invalid(grid[:, 1].reshape(gx.shape))
    ax.streamplot(gx, gy, u, w, color="w", linewidth=0.6, density=2.2, arrowsize=0.7)
    _draw_boundary(ax, domain, open_only=OPEN)
    ax.set_title("Stokes flow with three outlets open (1, 3, 4): speed and streamlines")

    for ax in axes:
        ax.set_aspect("equal")
        ax.set_xlim(-1.3, 7.3)
        ax.set_ylim(-0.6, 4.6)
        ax.set_xlabel("x")
        ax.set_ylabel("y")
    out = Path(args.out)
    fig.savefig(out, dpi=130)
    print(f"wrote {out}")
    return out


if __name__ == "__main__":
    main()
