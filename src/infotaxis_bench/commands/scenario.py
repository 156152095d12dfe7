"""`infotaxis-bench scenario check PATH`: validate a scenario file, summarise it, draw it.

Prints the node count, what each boundary group became (edges, length, and for a Stokes
family which bit of the outlet-set code opens it), the source prior and its admissible area,
the flow family; writes a PNG of the mesh, the tagged boundaries, the admissible source
region and one flow (Stokes: every outlet open; constant: theta = 0; file: the file's).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def add_parser(sub):
    p = sub.add_parser(
        "scenario", help="work with scenario files (.toml, .geo, .msh): `scenario check PATH`"
    )
    actions = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    c = actions.add_parser(
        "check",
        help="validate a scenario file, print what it became and draw it (PNG)",
        description=(
            "Validate a scenario file (.toml floor plan, or gmsh .geo / .msh with physical "
            "groups wall, inlet_*, outlet_*), print its mesh, boundary groups, source prior "
            "and flow family, and write a picture. See docs/own-geometry.md."
        ),
    )
    c.add_argument("path", help="the scenario file")
    c.add_argument("--h", type=float, default=None, help="mesh size (default: the file's)")
    c.add_argument("--out", default=None, help="PNG path (default: NAME-check.png here)")
    c.add_argument("--quiet", action="store_true", help="print nothing but errors")
    p.set_defaults(scenario=None)
    c.set_defaults(scenario=None)
    return p


def _edge_length(points: np.ndarray, edges: np.ndarray) -> float:
    return float(np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1).sum())


def summary(sc) -> list[str]:
    """The lines `scenario check` prints for a built `UserScenario`."""
    dom = sc.domain
    lines = [
        f"{sc.label} ({sc.name})",
        f"  mesh: {dom.n} nodes, {len(dom.triangles)} triangles, h = {dom.mesh.params['h']:g}, "
        f"area {dom.area:.4g}, content hash {dom.hash}",
        "  boundary groups:",
    ]
    seg_of = {}
    if sc.spec.geometry is not None:
        seg_of = {name: seg for seg, name in sc.spec.geometry.tags.items()}
    for name in ["wall", *sc.inlet_names, *sc.outlet_names]:
        e = dom.edge_groups[name]
        note = f"  (outer segment {seg_of[name]})" if name in seg_of else ""
        if sc.family == "stokes" and name in sc.outlet_names:
            note += f"  bit {sc.outlet_names.index(name)} of the outlet-set code"
        lines.append(
            f"    {name:<10} {len(e):5d} edges, length {_edge_length(dom.points, e):.4g}{note}"
        )
    region = sc.admissible_region
    frac = sc.admissible_nodes.mean()
    where = ", inside sources.region" if sc.spec.region is not None else ""
    lines.append(
        f"  sources: {sc.min_sources}..{sc.max_sources} bumps of width {sc.width:g}, "
        f"amplitudes {sc.amplitude_range[0]:g}..{sc.amplitude_range[1]:g}, margin "
        f"{sc.margin:g}{where}; admissible area {region.area:.4g} ({region.area / dom.area:.0%} "
        f"of the domain), {int(sc.admissible_nodes.sum())} admissible nodes ({frac:.0%})"
    )
    if sc.family == "constant":
        flow = "constant unit speed, angle theta ~ U[0, 2 pi)"
    elif sc.family == "stokes":
        k = sc.n_outlets
        flow = (
            f"Stokes from {', '.join(sc.inlet_names)} to a non-empty subset of {k} outlets "
            f"({2**k - 1} flows, unit mean speed)"
        )
    else:
        r = sc.flow_report
        flow = (
            f"from {sc.spec.velocity_file.name} ({r['source']}), scaled by "
            f"{r['scaled_by']:.4g} to unit mean speed, relative divergence "
            f"{r['relative_divergence']:.2e}"
        )
    lines.append(f"  flow: {flow}; Pe {sc.pe:g}, sensor noise sigma {sc.sigma:g}")
    return lines


def picture(sc):
    """A `matplotlib.figure.Figure`: mesh, tagged boundaries, admissible region, one flow."""
    import seaborn as sns
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure
    from matplotlib.tri import Triangulation

    dom = sc.domain
    p = dom.points
    fig = Figure(figsize=(7, 7 * np.ptp(p[:, 1]) / max(np.ptp(p[:, 0]), 1e-9) * 0.9 + 1))
    ax = fig.add_subplot()
    tri = Triangulation(p[:, 0], p[:, 1], dom.triangles)
    region = sc.admissible_region  # its raster: the smooth set the samplers use
    R = region._raster - region.width
    gx = region.lo[0] + region.step * np.arange(R.shape[0])
    gy = region.lo[1] + region.step * np.arange(R.shape[1])
    ax.contourf(gx, gy, R.T, levels=[0.0, np.inf], colors=["#cfe8cf"])
    ax.triplot(tri, color="0.75", lw=0.3)
    names = ["wall", *sc.inlet_names, *sc.outlet_names]
    colours = sns.color_palette("colorblind", len(names))
    colours[0] = (0.0, 0.0, 0.0)
    for name, colour in zip(names, colours, strict=True):
        e = dom.edge_groups[name]
        lc = LineCollection(p[e], colors=[colour], lw=1.5 if name == "wall" else 4, label=name)
        ax.add_collection(lc)
    if sc.spec.region is not None:
        r = np.vstack([sc.spec.region, sc.spec.region[:1]])
        ax.plot(r[:, 0], r[:, 1], ls="--", color="tab:green", lw=1, label="sources.region")
    if sc.family == "stokes":
        flow = sc.flow(np.ones(sc.n_outlets, dtype=bool))
        what = "Stokes flow, all outlets open"
    elif sc.family == "constant":
        flow = sc.flow(0.0)
        what = "constant flow, theta = 0"
    else:
        flow = sc.flow(None)
        what = "the file's flow"
    step = max(1, dom.n // 400)
    idx = np.arange(0, dom.n, step)
    v = flow.velocity
    ax.quiver(p[idx, 0], p[idx, 1], v[idx, 0], v[idx, 1], color="tab:blue", width=0.002)
    ax.set_aspect("equal")
    ax.set_title(
        f"{sc.label}: {dom.n} nodes; green: admissible source centres; arrows: {what}",
        fontsize=9,
    )
    ax.legend(loc="upper right", fontsize=7, framealpha=0.9)
    ax.set_xticks([])
    ax.set_yticks([])
    return fig


def run(args) -> int:
    from ..errors import UserInputError
    from ..paths import atomic_write
    from ..reports.figures import png_bytes
    from ..scenarios.user import UserScenario, is_scenario_file

    if not is_scenario_file(args.path):
        raise UserInputError(f"{args.path}: a scenario file ends in .toml, .geo or .msh")
    if args.out is not None and Path(args.out).suffix.lower() != ".png":
        raise UserInputError(f"--out {args.out}: the picture is a PNG; give a path ending in .png")
    sc = UserScenario(args.path, h=args.h)
    out = Path(args.out or f"{sc.label}-check.png")
    data = png_bytes(picture(sc))
    atomic_write(out, lambda tmp: Path(tmp).write_bytes(data))
    if not args.quiet:
        print("\n".join(summary(sc)))
        print(f"  picture: {out}")
    return 0
